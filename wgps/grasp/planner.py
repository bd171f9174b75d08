"""Grasping postures for the parallel gripper, computed on the object's best-fitting primitive.

The mesh is approximated by a cylinder, a box or a sphere (:mod:`wgps.grasp.primitives`), and the
posture is the primitive's: always a top-down approach, the grasp centre over the primitive's
centre at its mid-height (or, for a part lower than the fingers are long, as low as the fingertips
may go: a pinch by the rim, 1 mm above the table), closing
- for a box: across its narrower pair of vertical faces;
- for a cylinder: across its axis (an upright one: any horizontal direction; a lying or tilted
  one: the horizontal direction perpendicular to the axis);
- for a sphere: any horizontal direction.
Where the primitive leaves a choice, the direction nearest ``PREFERRED_CLOSING`` is taken.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh

from wgps.errors import WgpsError
from wgps.grasp.primitives import PrimitiveFit, fit_primitives
from wgps.scene.robot import GripperGeometry

#: Fingertip clearance above the table [m]: a pinch of a flat part needs the tips low; the grasp
#: routine's contacts (MuJoCo) let a tip that touches the table slide on it while closing.
TIP_CLEARANCE = 0.001
#: Least height of the part between the fingertips and its top [m] that the pads squeeze and hold
#: (5 mm parts lying flat: washers, plates; a flat gripper pad holds a 4 mm band).
MIN_PINCH = 0.004
#: Free space the open jaw needs beyond the object's width [m].
JAW_MARGIN = 0.01
#: Preferred closing direction in the world (Baxter's right hand at its initial pose); of the two
#: equivalent jaw orientations the one nearer this keeps the wrist (right_w2) away from its limits.
PREFERRED_CLOSING = np.array([0.0, 1.0, 0.0])
#: A cylinder within this tilt [deg] of vertical counts as upright (any closing direction).
UPRIGHT_TILT_DEG = 10.0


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
    primitive: PrimitiveFit | None = None
    """The primitive the posture was computed on (in the object frame)."""


_FITS: dict[int, tuple[trimesh.Trimesh, PrimitiveFit]] = {}


def best_primitive(mesh: trimesh.Trimesh) -> PrimitiveFit:
    """The best-fitting primitive of ``mesh`` (computed once per mesh object)."""
    cached = _FITS.get(id(mesh))
    if cached is None or cached[0] is not mesh:
        cached = _FITS[id(mesh)] = (mesh, fit_primitives(mesh)[0])
    return cached[1]


def _horizontal(v: np.ndarray) -> np.ndarray | None:
    h = np.array([v[0], v[1], 0.0])
    n = np.linalg.norm(h)
    return h / n if n > 1e-6 else None


def _closing_and_width(fit: PrimitiveFit, R: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Closing direction (horizontal, world), object width across it and the primitive's half height [m];
    :data:`PREFERRED_CLOSING` where the primitive leaves it free."""
    if fit.kind == "sphere":
        r = fit.size["radius"]
        return PREFERRED_CLOSING.copy(), 2.0 * r, r
    if fit.kind == "cylinder":
        r, h = fit.size["radius"], fit.size["height"]
        axis = R[:, 2]
        half_height = 0.5 * h * abs(axis[2]) + r * math.sqrt(max(0.0, 1.0 - axis[2] ** 2))
        across = _horizontal(np.cross(axis, [0.0, 0.0, 1.0]))
        if abs(axis[2]) > math.cos(math.radians(UPRIGHT_TILT_DEG)) or across is None:
            return PREFERRED_CLOSING.copy(), 2.0 * r, half_height
        return across, 2.0 * r, half_height
    extents = np.asarray(fit.size["extents"])
    up = int(np.argmax(np.abs(R[2, :])))
    side = [i for i in range(3) if i != up]
    narrow = min(side, key=lambda i: extents[i])
    closing = _horizontal(R[:, narrow])
    if closing is None:
        closing = PREFERRED_CLOSING.copy()
    half_height = 0.5 * float(np.abs(R[2, :]) @ extents)
    return closing, float(extents[narrow]), half_height


def plan_grasp(
    mesh: trimesh.Trimesh,
    object_pose: np.ndarray,
    table_top_z: float,
    gripper: GripperGeometry,
) -> GraspPosture:
    """Top-down grasp of ``mesh`` (object frame) placed at ``object_pose`` ([4, 4], world), on its best primitive."""
    fit = best_primitive(mesh)
    P = object_pose @ fit.pose
    closing, width, half_height = _closing_and_width(fit, P[:3, :3])
    if width > gripper.max_opening - JAW_MARGIN:
        raise GraspError(
            f"object is too large for the gripper: its {fit.kind} is {width * 100:.1f} cm across the jaw, "
            f"the jaw opens to {gripper.max_opening * 100:.1f} cm"
        )
    if closing @ PREFERRED_CLOSING < 0:
        closing = -closing
    centre = P[:3, 3]
    top = centre[2] + half_height
    tip_depth = gripper.mount_offset + gripper.finger_length - gripper.tool_offset
    z = max(float(centre[2]), table_top_z + TIP_CLEARANCE + tip_depth)
    if top - (z - tip_depth) < MIN_PINCH:
        raise GraspError(
            f"object is too flat to grasp: {100 * 2 * half_height:.1f} cm tall, the fingertips pinch from "
            f"{100 * (TIP_CLEARANCE + MIN_PINCH):.1f} cm"
        )
    approach = np.array([0.0, 0.0, -1.0])
    x_axis = np.cross(closing, approach)
    pose = np.eye(4)
    pose[:3, 0] = x_axis
    pose[:3, 1] = closing
    pose[:3, 2] = approach
    pose[:3, 3] = [centre[0], centre[1], z]
    return GraspPosture(tool_pose=pose, width=width, height=z - table_top_z, primitive=fit)
