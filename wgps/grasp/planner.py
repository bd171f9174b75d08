"""Grasping postures for the parallel gripper: a top-down grasp across the object's narrowest width.

The object's convex hull, seen from above, is swept over closing directions; the gripper closes
along the direction of minimum width (for a box: across a pair of faces; for an upright
cylinder or a sphere: any direction through the axis), centred on that band, at mid-height or
as low as the fingertips may go above the table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh

from wgps.errors import WgpsError
from wgps.scene.robot import GripperGeometry

#: Fingertip clearance above the table [m].
TIP_CLEARANCE = 0.004
#: Free space the open jaw needs beyond the object's width [m].
JAW_MARGIN = 0.01
#: Preferred closing direction in the world (Baxter's right hand at its initial pose); of the two
#: equivalent jaw orientations the one nearer this keeps the wrist (right_w2) away from its limits.
PREFERRED_CLOSING = np.array([0.0, 1.0, 0.0])


class GraspError(WgpsError):
    """The object cannot be grasped by this gripper."""


@dataclass
class GraspPosture:
    """Where the gripper goes: the tool frame at the grasp (z = approach, y = closing direction)."""

    tool_pose: np.ndarray
    """[4, 4] tool (grasp-centre) frame in the world."""
    width: float
    """Object width across the jaw [m]."""
    height: float
    """Grasp centre height above the table [m]."""


def _min_width_direction(points_xy: np.ndarray, samples: int = 180) -> tuple[float, float, float]:
    """Angle [rad] of the closing direction of minimum width, that width and the band centre offset."""
    angles = np.linspace(0.0, math.pi, samples, endpoint=False)
    dirs = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    proj = points_xy @ dirs.T  # [P, A]
    widths = proj.max(axis=0) - proj.min(axis=0)
    # Round-off makes symmetric shapes prefer arbitrary angles: keep the first within 0.1 mm of the best.
    best = int(np.flatnonzero(widths <= widths.min() + 1e-4)[0])
    centre = 0.5 * (proj[:, best].max() + proj[:, best].min())
    return float(angles[best]), float(widths[best]), float(centre)


def plan_grasp(mesh: trimesh.Trimesh, object_pose: np.ndarray, table_top_z: float, gripper: GripperGeometry) -> GraspPosture:
    """Top-down grasp of ``mesh`` (object frame) placed at ``object_pose`` ([4, 4], world)."""
    hull = mesh.convex_hull.vertices
    world = hull @ object_pose[:3, :3].T + object_pose[:3, 3]
    angle, width, centre_along = _min_width_direction(world[:, :2])
    if width > gripper.max_opening - JAW_MARGIN:
        raise GraspError(
            f"object is too large for the gripper: narrowest width {width * 100:.1f} cm, "
            f"the jaw opens to {gripper.max_opening * 100:.1f} cm"
        )
    closing = np.array([math.cos(angle), math.sin(angle), 0.0])
    if closing @ PREFERRED_CLOSING < 0:
        closing = -closing
    across = np.array([-closing[1], closing[0], 0.0])
    along = world[:, :2] @ across[:2]
    c_closing = centre_along if closing[0] * math.cos(angle) + closing[1] * math.sin(angle) > 0 else -centre_along
    xy = closing[:2] * c_closing + across[:2] * 0.5 * (along.max() + along.min())
    bottom, top = world[:, 2].min(), world[:, 2].max()
    tip_depth = gripper.mount_offset + gripper.finger_length - gripper.tool_offset
    z = max(0.5 * (bottom + top), table_top_z + TIP_CLEARANCE + tip_depth)
    if top - (z - tip_depth) < 0.008:
        raise GraspError(f"object is too flat to grasp: {100 * (top - bottom):.1f} cm tall")
    approach = np.array([0.0, 0.0, -1.0])
    x_axis = np.cross(closing, approach)
    pose = np.eye(4)
    pose[:3, 0] = x_axis
    pose[:3, 1] = closing
    pose[:3, 2] = approach
    pose[:3, 3] = [xy[0], xy[1], z]
    return GraspPosture(tool_pose=pose, width=width, height=z - table_top_z)
