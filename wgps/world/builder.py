"""Config + task stage + URDF -> the Newton model of W worlds, and where each world's parts sit in it.

Built once per World: a single-world template (the robot from its URDF, the table and object from the
stage) is replicated W times and finalised into one ``newton.Model``. The template is kept, so a
:meth:`WorldModel.replica` of more worlds reads no USD or URDF again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Self

import newton
import numpy as np
import warp as wp

from wgps.config import WorldConfig
from wgps.errors import WgpsError
from wgps.scene.prims import OBJECT_PRIM
from wgps.scene.robot import (
    ARM_JOINTS,
    FINGER_JOINTS,
    HAND_BODY,
    GripperGeometry,
    RobotDescription,
    build_right_arm_urdf,
    find_package_urdf,
)
from wgps.scene.stage import TaskScene, load_task
from wgps.transforms import to_wp_transform
from wgps.world.camera import check_resolution


@dataclass(frozen=True)
class Template:
    """One world of the task, before replication."""

    builder: newton.ModelBuilder
    info: dict
    """``add_usd``'s result (its ``path_body_map`` finds the object's body)."""
    robot: RobotDescription


def build_template(cfg: WorldConfig, task: TaskScene, gripper: GripperGeometry) -> Template:
    """The single-world builder: the arm from the task's URDF (cut to the right arm and ``gripper``) at its
    mount, then the stage's table and object, with the config's contact parameters."""
    urdf = find_package_urdf(task.robot_urdf)
    robot = build_right_arm_urdf(urdf, gripper)
    b = newton.ModelBuilder()
    b.default_shape_cfg.ke = cfg.sim.contact_ke
    b.default_shape_cfg.kd = cfg.sim.contact_kd
    b.default_shape_cfg.kf = cfg.sim.contact_kf
    b.default_shape_cfg.mu = cfg.sim.contact_mu
    mount = task.robot_base @ robot.mount_in_base
    b.add_urdf(
        robot.urdf_xml,
        xform=to_wp_transform(mount),
        floating=False,
        collapse_fixed_joints=True,
        enable_self_collisions=False,
    )
    n_robot_shapes = b.shape_count
    result = b.add_usd(task.stage, ignore_paths=["/World/Robot", "/World/Camera", "/World/Light"])
    # Solver contact parameters come from the config, friction from the USD materials. The object and
    # the table (whose only partner is the object) get a stiffness proportional to the object's mass:
    # one contact frequency for every part, so a light part resting on tens of contact points keeps
    # within the explicit solver's limit (dt_sub * sqrt(N ke / m) < 2).
    obj_body = result["path_body_map"].get(OBJECT_PRIM)
    object_ke = cfg.sim.object_contact_ke_per_kg * b.body_mass[obj_body] if obj_body is not None else None
    for i in range(b.shape_count):
        robot_shape = i < n_robot_shapes
        b.shape_material_ke[i] = cfg.sim.contact_ke if robot_shape or object_ke is None else object_ke
        b.shape_material_kd[i] = cfg.sim.contact_kd
        b.shape_material_kf[i] = cfg.sim.contact_kf
        if robot_shape:
            b.shape_material_mu[i] = cfg.sim.contact_mu
    return Template(b, result, robot)


class WorldModel:
    """The Newton model of W worlds of the grasping task and the indices of each world's arm, fingers,
    hand and object in it (the base of :class:`~wgps.world.stepper.Stepper`, which steps it).

    Args:
        cfg: the world configuration.
        num_worlds: W, the number of worlds (conditions x samples).
        task: an already loaded task stage (else read from ``cfg.scene``).
        requires_grad: allocate gradients (for linearising the step through ``wp.Tape``).
    """

    def __init__(
        self,
        cfg: WorldConfig,
        num_worlds: int = 1,
        task: TaskScene | None = None,
        requires_grad: bool = False,
        _template: Template | None = None,
    ):
        if num_worlds < 1:
            raise WgpsError(f"num_worlds must be >= 1, got {num_worlds}")
        self.cfg = cfg.validate()
        self.num_worlds = W = num_worlds
        self.device = wp.get_device(cfg.sim.device) if device_available(cfg.sim.device) else None
        if self.device is None:
            raise WgpsError(f"Warp device {cfg.sim.device!r} is not available on this machine")
        self.task = task or load_task(cfg.scene)
        check_resolution(self.task, cfg)
        self.gripper = GripperGeometry(pad_tilt=math.radians(cfg.gripper.pad_tilt_deg))
        self.dt = 1.0 / cfg.sim.control_hz
        self._template = _template or build_template(cfg, self.task, self.gripper)
        self.robot = self._template.robot
        builder = newton.ModelBuilder()
        builder.replicate(self._template.builder, copy_count=W)
        self.model = builder.finalize(device=self.device, requires_grad=requires_grad)
        self._index(self._template.builder, self._template.info)
        self._arm_model: tuple[newton.Model, int] | None = None

    def replica(self, num_worlds: int, requires_grad: bool = False) -> Self:
        """A World of the same task and config with ``num_worlds`` worlds, built from this one's
        single-world template (no USD or URDF is read again)."""
        return type(self)(self.cfg, num_worlds, task=self.task, requires_grad=requires_grad, _template=self._template)

    def _index(self, single: newton.ModelBuilder, info: dict):
        names = [label.split("/")[-1] for label in single.joint_label]
        try:
            arm_j = [names.index(n) for n in ARM_JOINTS]
            finger_j = [names.index(n) for n in FINGER_JOINTS]
        except ValueError as exc:
            raise WgpsError(f"robot model lacks a joint: {exc}") from None
        body_names = [label.split("/")[-1] for label in single.body_label]
        hand = body_names.index(HAND_BODY)
        obj_body = info["path_body_map"].get(OBJECT_PRIM)
        if obj_body is None:
            raise WgpsError(f"{OBJECT_PRIM} was not loaded as a rigid body")
        obj_joint = [j for j in range(single.joint_count) if single.joint_child[j] == obj_body][0]
        W = self.num_worlds
        nq, nqd, nb = single.joint_coord_count, single.joint_dof_count, single.body_count
        qd_start = single.joint_qd_start
        q_start = single.joint_q_start
        #: Joint coordinates and dofs per world: world w's start at w times these.
        self.coords_per_world, self.dofs_per_world = nq, nqd
        self.arm_dofs = np.array([[w * nqd + qd_start[j] for j in arm_j] for w in range(W)])
        self.arm_coords = np.array([[w * nq + q_start[j] for j in arm_j] for w in range(W)])
        self.finger_dofs = np.array([[w * nqd + qd_start[j] for j in finger_j] for w in range(W)])
        self.finger_coords = np.array([[w * nq + q_start[j] for j in finger_j] for w in range(W)])
        self.object_coords = np.array([w * nq + q_start[obj_joint] for w in range(W)])
        self.object_body = np.array([w * nb + obj_body for w in range(W)])
        self.hand_body = np.array([w * nb + hand for w in range(W)])
        #: [W, 2] the finger bodies (the pads' frames: each pad's inner face, FINGER_JOINTS' order)
        self.finger_body = np.array([[w * nb + single.joint_child[j] for j in finger_j] for w in range(W)])
        arts = self.model.articulation_count // W
        art_of_joint0 = single.joint_articulation[arm_j[0]]
        self._is_arm_articulation = [(a % arts) == art_of_joint0 for a in range(self.model.articulation_count)]
        d = self.device
        self._arm_dofs_wp = wp.array(self.arm_dofs.astype(np.int32), dtype=int, device=d)
        self._finger_dofs_wp = wp.array(self.finger_dofs.astype(np.int32), dtype=int, device=d)
        self._hand_wp = wp.array(self.hand_body.astype(np.int32), dtype=int, device=d)
        self.effort_limit = np.array([single.joint_effort_limit[qd_start[j]] for j in arm_j])
        self._effort_wp = wp.array(self.effort_limit, dtype=float, device=d)
        self.joint_limits = np.array(
            [[single.joint_limit_lower[qd_start[j]], single.joint_limit_upper[qd_start[j]]] for j in arm_j]
        )
        ga = self.robot.gripper_base_in_hand
        tool = ga @ np.array([0.0, 0.0, self.gripper.tool_offset, 1.0])
        ys = ga[:3, 1]
        zs = ga[:3, 2]
        #: The 3 gripper points in the hand body frame [m]: behind the grasp centre on the approach
        #: axis, and 4 cm either side of it across the fingers.
        self.points_local = np.stack([tool[:3] - 0.05 * zs, tool[:3] + 0.04 * ys, tool[:3] - 0.04 * ys])
        self.tool_in_hand = ga.copy()
        self.tool_in_hand[:3, 3] = tool[:3]
        self._points_wp = wp.array(self.points_local, dtype=wp.vec3, device=d)
        self.initial_q = self.task.initial_q.copy()
        # Arm armature (rotor inertia) and finger armature; damping stays as the URDF gives it.
        arm = self.model.joint_armature.numpy()
        arm[self.arm_dofs.reshape(-1)] = self.cfg.sim.armature
        arm[self.finger_dofs.reshape(-1)] = self.cfg.sim.finger_armature
        self.model.joint_armature.assign(arm)

    def arm_model(self) -> tuple[newton.Model, int]:
        """A robot-only copy of the arm (no object, no contacts) and its hand body's index: the model IK
        runs on, built once per World (reading the URDF costs ~0.9 s)."""
        if self._arm_model is None:
            b = newton.ModelBuilder()
            mount = self.task.robot_base @ self.robot.mount_in_base
            b.add_urdf(self.robot.urdf_xml, xform=to_wp_transform(mount), floating=False, collapse_fixed_joints=True)
            names = [label.split("/")[-1] for label in b.body_label]
            self._arm_model = (b.finalize(device=self.device), names.index(HAND_BODY))
        return self._arm_model


def device_available(name: str) -> bool:
    try:
        wp.get_device(name)
        return True
    except Exception:  # noqa: BLE001 -- Warp raises a bare Exception for an unknown device
        return False
