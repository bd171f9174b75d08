"""What a task needs before compute is spent on it, from the stage and the config alone (no simulation):
at every placement the object stands on the table, within the arm's reach and in the camera's view, the
camera sees the table, and the grip can hold the object's weight.

These are necessary conditions, each a bound the numbers can be checked against: the reach is the arm's
link lengths summed from the shoulder to the grasp centre (the planner's IK is the sufficient test, and
runs per trial), the hold is Coulomb friction on two pads, 2 mu F >= m g. A value that passes every type
and range check of the config but fails one of these describes no task the arm can do, and
:func:`check_task` refuses it with one line naming the value and the range it must lie in.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np

from wgps.errors import WgpsError
from wgps.scene.prims import table_range
from wgps.scene.robot import ARM_JOINTS, GripperGeometry, RobotDescription, joint_transform
from wgps.transforms import placed_pose

GRAVITY = 9.81
"""[m/s^2]"""


def arm_reach(robot: RobotDescription, gripper: GripperGeometry) -> tuple[np.ndarray, float]:
    """(the shoulder: the first arm joint's origin in the mount frame [3] [m], the farthest the grasp centre
    can be from it [m]: every later joint offset, the hand's fixed offsets and the tool offset, summed)."""
    joints = {j.get("name"): j for j in ET.fromstring(robot.urdf_xml).findall("joint")}
    shoulder = joint_transform(joints[ARM_JOINTS[0]])[:3, 3]
    links = sum(float(np.linalg.norm(joint_transform(joints[n])[:3, 3])) for n in ARM_JOINTS[1:])
    hand = float(np.linalg.norm(robot.gripper_base_in_hand[:3, 3]))
    return shoulder, links + hand + gripper.tool_offset


def envelope(conditions: np.ndarray | None, spread: float | None) -> np.ndarray:
    """[N, 3] placements [dx, dy, yaw] that stand for a set: ``conditions`` themselves, or for placements
    drawn up to ``spread`` [m] off in x and y at any yaw, the square's corners at four yaws."""
    if spread is None:
        return np.asarray(conditions, dtype=np.float64).reshape(-1, 3)
    corners = [(sx * spread, sy * spread) for sx in (-1, 1) for sy in (-1, 1)]
    return np.array([(x, y, yaw) for x, y in corners for yaw in np.arange(4) * math.pi / 4])


def task_problems(
    cfg, task, robot: RobotDescription, gripper: GripperGeometry, placements: np.ndarray, what: str
) -> list[str]:
    """One line per way ``placements`` [N, 3] of ``task``'s object (``what`` names them) make no task."""
    problems = []
    verts = np.asarray(task.object_mesh.vertices, dtype=np.float64)
    lo, hi = table_range(task.stage.GetPrimAtPath(task.table_prim))
    mount = task.robot_base @ robot.mount_in_base
    shoulder_local, reach = arm_reach(robot, gripper)
    shoulder = mount[:3, :3] @ shoulder_local + mount[:3, 3]
    aspect = cfg.camera.width / cfg.camera.height
    for c in placements:
        pose = placed_pose(task.object_placement, c)
        v = verts @ pose[:3, :3].T + pose[:3, 3]
        at = f"{what} at [dx, dy, yaw] = [{c[0]:+.3f}, {c[1]:+.3f}, {c[2]:+.2f}]"
        vmin, vmax = v[:, :2].min(axis=0), v[:, :2].max(axis=0)
        for k, axis in enumerate("xy"):
            if vmin[k] < lo[k] or vmax[k] > hi[k]:
                d = c[k]
                problems.append(
                    f"{at}: the object reaches {axis} = {vmin[k]:.3f} to {vmax[k]:.3f} m, off the table "
                    f"({lo[k]:.3f} to {hi[k]:.3f} m); keep d{axis} within [{d + lo[k] - vmin[k]:+.3f}, "
                    f"{d + hi[k] - vmax[k]:+.3f}] m"
                )
        top = np.array([pose[0, 3], pose[1, 3], v[:, 2].max()])
        dist = float(np.linalg.norm(top - shoulder))
        if dist > reach:
            problems.append(
                f"{at}: the object's top is {dist:.3f} m from the arm's shoulder, beyond its reach of "
                f"{reach:.3f} m; place it within {reach:.3f} m of the shoulder at "
                f"({shoulder[0]:.3f}, {shoulder[1]:.3f}, {shoulder[2]:.3f}) m"
            )
        if task.camera is not None and not task.camera.in_view(v.mean(axis=0), aspect):
            problems.append(f"{at}: the object is outside the camera's view (its centre projects off the image)")
    if task.camera is not None:
        top_z = hi[2]
        grid = [(x, y, top_z) for x in np.linspace(lo[0], hi[0], 5) for y in np.linspace(lo[1], hi[1], 5)]
        if not task.camera.in_view(np.array(grid), aspect).any():
            problems.append(f"the camera {task.camera.prim_path} sees no part of the table; aim it at the table")
    holds = 2.0 * cfg.sim.contact_mu * cfg.gripper.grip_force / GRAVITY
    if task.object_mass > holds:
        problems.append(
            f"{what}: its mass {task.object_mass:.3f} kg is more than the grip can hold, 2 x sim.contact_mu x "
            f"gripper.grip_force / g = {holds:.3f} kg; raise gripper.grip_force or lighten the object"
        )
    return problems


def check_task(cfg, conditions: np.ndarray | None = None, spread: float | None = None, what: str = "") -> None:
    """Refuse ``cfg``'s task where :func:`task_problems` finds one, at ``conditions`` [N, 3] or at
    placements up to ``spread`` m off (default: ``cfg.scene.conditions``): a :class:`WgpsError`, one line."""
    # deferred: as everywhere the stage is read (pxr loads with it)
    from wgps.scene.robot import build_right_arm_urdf, find_package_urdf
    from wgps.scene.stage import load_task

    task = load_task(cfg.scene)
    gripper = GripperGeometry(pad_tilt=math.radians(cfg.gripper.pad_tilt_deg))
    robot = build_right_arm_urdf(find_package_urdf(task.robot_urdf), gripper)
    if conditions is None and spread is None:
        conditions = np.asarray(cfg.scene.conditions)
    what = what or f"object {task.object_source}"
    problems = task_problems(cfg, task, robot, gripper, envelope(conditions, spread), what)
    if not problems:
        return
    more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
    if spread is not None and not task_problems(cfg, task, robot, gripper, envelope(None, 0.0), what):
        lo, hi = 0.0, spread  # the largest spread that passes, to 1 mm
        while hi - lo > 1e-3:
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if not task_problems(cfg, task, robot, gripper, envelope(None, mid), what) else (lo, mid)
        more += f"; a spread up to {lo:.3f} m keeps every placement feasible"
    raise WgpsError(problems[0] + more)
