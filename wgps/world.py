"""The batched Newton world: W copies of the task (robot, gripper, table, object) in one model.

Every array crossing this module's boundary is numpy, world-major: ``[W, ...]``. A single world
is the case W = 1. The state vector of world w is::

    x[w] = [q (7) [rad], qdot (7) [rad/s], eef points - target points (9) [m], their velocities (9) [m/s]]

The 3 end-effector points are fixed in the gripper frame: one on the approach axis behind the
grasp centre, two across the fingers; the target points are the same 3 points at the grasping
posture.
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass

import newton
import numpy as np
import warp as wp

from wgps.config import WorldConfig
from wgps.errors import SimulationError, WgpsError
from wgps.grasp.planner import GraspPosture, plan_grasp
from wgps.scene.robot import (
    ARM_JOINTS,
    FINGER_JOINTS,
    HAND_BODY,
    GripperGeometry,
    build_right_arm_urdf,
    find_package_urdf,
)
from wgps.scene.stage import OBJECT_PRIM, SceneError, TaskScene, load_task
from wgps.transforms import matrix_from_quat, quat_from_matrix, to_wp_transform

DQ = 7  # arm joints
#: A missed grasp whose object moved more than this on the table [m] was pushed away.
PUSHED_AWAY = 0.02
DX = 32  # state dimension
N_POINTS = 3


@wp.kernel
def _actuate(
    u: wp.array2d[float],
    gravity_f: wp.array[float],
    arm_dofs: wp.array2d[int],
    effort: wp.array[float],
    gravity_scale: float,
    finger_dofs: wp.array2d[int],
    finger_f: float,
    joint_f: wp.array[float],
):
    w, j = wp.tid()
    dof = arm_dofs[w, j]
    tau = wp.clamp(u[w, j], -effort[j], effort[j])
    joint_f[dof] = tau + gravity_scale * gravity_f[dof]
    if j < 2:
        joint_f[finger_dofs[w, j]] = finger_f


@wp.kernel
def _eef_state(
    body_q: wp.array[wp.transform],
    body_qd: wp.array[wp.spatial_vector],
    body_com: wp.array[wp.vec3],
    hand_body: wp.array[int],
    points_local: wp.array[wp.vec3],
    target_points: wp.array2d[wp.vec3],
    out: wp.array2d[float],
):
    """out[w] = [p_k - target_k (3 x 3), dp_k/dt (3 x 3)] with p_k the gripper points in the world."""
    w, k = wp.tid()
    b = hand_body[w]
    X = body_q[b]
    p = wp.transform_point(X, points_local[k])
    qd = body_qd[b]
    r = p - wp.transform_point(X, body_com[b])
    v = wp.spatial_top(qd) + wp.cross(wp.spatial_bottom(qd), r)
    e = p - target_points[w, k]
    for i in range(3):
        out[w, 3 * k + i] = e[i]
        out[w, 9 + 3 * k + i] = v[i]


@dataclass
class GraspOutcome:
    """Result of the grasp routine, per world."""

    success: np.ndarray
    """[W] bool: the object is held between the fingers, clear of the table, at the initial configuration."""
    lift: np.ndarray
    """[W] height of the object's lowest point above the table at the end [m]."""
    offset: np.ndarray
    """[W] distance from the object's centre to the grasp centre at the end [m]."""
    slip: np.ndarray
    """[W] displacement of the object in the gripper frame from closed to the end [m]."""
    reach_xy: np.ndarray
    """[W] horizontal distance of the grasp centre from the true object's planned grasp at the episode's end [m]."""
    reach_z: np.ndarray
    """[W] height of the grasp centre above the true object's planned grasp at the episode's end [m]."""
    reach_closing: np.ndarray
    """[W] of ``reach_xy``, the part along the fingers' (horizontal) closing direction [m]."""
    reach_lateral: np.ndarray
    """[W] of ``reach_xy``, the part square to the closing direction, along the finger pads [m]."""
    pushed: np.ndarray
    """[W] how far the object moved on the table during the episode, before the fingers closed [m]."""
    closed_offset: np.ndarray
    """[W] distance from the object's centre to the grasp centre once the fingers closed [m]."""
    reason: np.ndarray
    """[W] str: "held", or why not: "missed" (not between the fingers when they closed), "pushed away"
    (likewise, after the episode moved it), "slipped" (between the fingers, but not lifted clear of
    the table) or "dropped on return" (between the fingers when closed, out of them at the end)."""


def random_conditions(n: int, spread: float, rng: np.random.Generator) -> np.ndarray:
    """[n, 3] random placements [dx, dy, yaw]: offsets up to ``spread`` m in x and y, any yaw in [0, pi)."""
    c = np.zeros((n, 3))
    c[:, :2] = rng.uniform(-spread, spread, (n, 2))
    c[:, 2] = rng.uniform(0.0, np.pi, n)
    return c


def random_colours(n: int, share: float, rng: np.random.Generator) -> np.ndarray:
    """[n, 3] sRGB object colours: a ``share`` of them uniform in hue, saturation and brightness (>= 0.25),
    the others NaN (the object's own colour)."""
    hsv = rng.uniform([0.0, 0.0, 0.25], [1.0, 1.0, 1.0], (n, 3))
    rgb = np.array([colorsys.hsv_to_rgb(*c) for c in hsv])
    rgb[rng.uniform(0.0, 1.0, n) >= share] = np.nan
    return rgb


def _cosine_blend(ramp_steps: int, total_steps: int) -> np.ndarray:
    """[total_steps, 1, 1] blend weights rising from 0 to 1 over ``ramp_steps`` (a cosine), then held at 1."""
    s = np.minimum(1.0, np.arange(1, total_steps + 1) / ramp_steps)
    return (0.5 - 0.5 * np.cos(np.pi * s))[:, None, None]


class World:
    """W worlds of the grasping task, stepped together in one Newton model.

    Args:
        cfg: the world configuration.
        num_worlds: W, the number of worlds (conditions x samples).
        task: an already loaded task stage (else read from ``cfg.scene``).
        requires_grad: allocate gradients (for linearising the step through ``wp.Tape``).

    Besides the episode (``reset``, ``step``, ``state``, ``render``, ``grasp``) a World offers the
    surface that linearises its step (:mod:`wgps.dynamics.analytic`): :meth:`replica` (more worlds
    of the same task, nothing reloaded), :meth:`place_joint_state`, :meth:`collide`,
    :meth:`gravity_into`, :meth:`launch_actuation`, :meth:`launch_eef_terms`, :meth:`actuate` and
    :meth:`simulate`.
    """

    def __init__(
        self,
        cfg: WorldConfig,
        num_worlds: int = 1,
        task: TaskScene | None = None,
        requires_grad: bool = False,
        _template: tuple | None = None,
    ):
        if num_worlds < 1:
            raise WgpsError(f"num_worlds must be >= 1, got {num_worlds}")
        self.cfg = cfg.validate()
        self.num_worlds = W = num_worlds
        self.device = wp.get_device(cfg.sim.device) if _device_available(cfg.sim.device) else None
        if self.device is None:
            raise WgpsError(f"Warp device {cfg.sim.device!r} is not available on this machine")
        self.task = task or load_task(cfg.scene)
        _check_resolution(self.task, cfg)
        self.gripper = GripperGeometry(pad_tilt=math.radians(cfg.gripper.pad_tilt_deg))
        #: [3] closing direction of grasps whose yaw is free (grasp.free_closing); None: the planner's own
        self.free_closing = camera_depth_direction(self.task) if cfg.grasp.free_closing == "camera_depth" else None
        self.dt = 1.0 / cfg.sim.control_hz

        if _template is None:
            _template = self._build_single_world()
        else:
            self.robot = _template[2]
        self._template = _template
        single, info = _template[:2]
        builder = newton.ModelBuilder()
        builder.replicate(single, copy_count=W)
        self.model = builder.finalize(device=self.device, requires_grad=requires_grad)
        self._index(single, info)

        self.solver = newton.solvers.SolverFeatherstone(self.model, use_tile_gemm=cfg.sim.use_tile_gemm)
        self.collision = newton.CollisionPipeline(self.model)
        self.contacts = self.collision.contacts()
        self.state_0 = self.model.state()
        self.state_1 = self.model.state()
        self._first_state = self.state_0
        self.control = self.model.control()
        #: Warp graphs of :meth:`simulate`'s substep loop, by (substeps, collide_every, starting buffer).
        self._graphs: dict[tuple, object] = {}
        self._ran_plain: set[tuple] = set()
        d = self.device
        self._u = wp.zeros((W, DQ), dtype=float, device=d)
        self._gravity = wp.zeros(self.model.joint_dof_count, dtype=float, device=d)
        self._eef = wp.zeros((W, 18), dtype=float, device=d)
        self._targets = wp.zeros((W, N_POINTS), dtype=wp.vec3, device=d)
        self._believed_targets = wp.zeros((W, N_POINTS), dtype=wp.vec3, device=d)
        self._arm_mask = wp.array(self._is_arm_articulation, dtype=bool, device=d)
        self._finger_f = 0.0
        self._episode_gains()
        self._mujoco = None
        self._arm_model = None
        self.t = 0
        self.grasps: list[GraspPosture] = []
        self._camera = None
        self._object_colours: np.ndarray | None = None
        """[shapes, 3] the model's own shape colours, kept by the first set_object_colours."""
        self._object_shapes: np.ndarray | None = None
        """[S] the objects' shapes, and [S] the world of each (both found by the first set_object_colours)."""
        self._object_shape_world: np.ndarray | None = None
        #: Optional :class:`wgps.recording.Recorder` that logs a frame after every control step.
        self.recorder = None
        self.reset()

    # -- construction ------------------------------------------------------------------------

    def _build_single_world(self):
        cfg, task = self.cfg, self.task
        urdf = find_package_urdf(task.robot_urdf)
        self.robot = build_right_arm_urdf(urdf, self.gripper)
        b = newton.ModelBuilder()
        b.default_shape_cfg.ke = cfg.sim.contact_ke
        b.default_shape_cfg.kd = cfg.sim.contact_kd
        b.default_shape_cfg.kf = cfg.sim.contact_kf
        b.default_shape_cfg.mu = cfg.sim.contact_mu
        mount = task.robot_base @ self.robot.mount_in_base
        b.add_urdf(
            self.robot.urdf_xml,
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
            robot = i < n_robot_shapes
            b.shape_material_ke[i] = cfg.sim.contact_ke if robot or object_ke is None else object_ke
            b.shape_material_kd[i] = cfg.sim.contact_kd
            b.shape_material_kf[i] = cfg.sim.contact_kf
            if robot:
                b.shape_material_mu[i] = cfg.sim.contact_mu
        return b, result, self.robot

    def replica(self, num_worlds: int, requires_grad: bool = False) -> World:
        """A World of the same task and config with ``num_worlds`` worlds, built from this one's
        single-world template (no USD or URDF is read again)."""
        return World(self.cfg, num_worlds, task=self.task, requires_grad=requires_grad, _template=self._template)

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
        self._nq, self._nqd = nq, nqd
        self.arm_dofs = np.array([[w * nqd + qd_start[j] for j in arm_j] for w in range(W)])
        self.arm_coords = np.array([[w * nq + q_start[j] for j in arm_j] for w in range(W)])
        self.finger_dofs = np.array([[w * nqd + qd_start[j] for j in finger_j] for w in range(W)])
        self.finger_coords = np.array([[w * nq + q_start[j] for j in finger_j] for w in range(W)])
        self.object_coords = np.array([w * nq + q_start[obj_joint] for w in range(W)])
        self.object_body = np.array([w * nb + obj_body for w in range(W)])
        self.hand_body = np.array([w * nb + hand for w in range(W)])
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

    # -- gains per phase ---------------------------------------------------------------------

    def _set_gains(self, arm_ke: float, arm_kd: float, finger_ke: float, finger_kd: float):
        ke = self.model.joint_target_ke.numpy()
        kd = self.model.joint_target_kd.numpy()
        ke[self.arm_dofs.reshape(-1)] = arm_ke
        kd[self.arm_dofs.reshape(-1)] = arm_kd
        ke[self.finger_dofs.reshape(-1)] = finger_ke
        kd[self.finger_dofs.reshape(-1)] = finger_kd
        self.model.joint_target_ke.assign(ke)
        self.model.joint_target_kd.assign(kd)

    def _episode_gains(self):
        """Episode: arm torque-controlled (zero gains), fingers held open by a PD drive."""
        g = self.cfg.gripper
        self._set_gains(0.0, 0.0, g.finger_kp, g.finger_kd)
        self._finger_f = 0.0
        self.model.shape_material_kf.fill_(self.cfg.sim.episode_contact_kf)

    def _set_targets(self, arm_q: np.ndarray | None, finger_q: float):
        tq = self.control.joint_target_q.numpy()
        if arm_q is not None:
            tq[self.arm_coords] = arm_q
        tq[self.finger_coords] = finger_q
        self.control.joint_target_q.assign(tq)
        self.control.joint_target_qd.zero_()

    # -- episode -----------------------------------------------------------------------------

    def default_conditions(self) -> np.ndarray:
        """[W, 3] conditions from the config, cycled over the worlds."""
        c = np.asarray(self.cfg.scene.conditions, dtype=np.float64)
        return c[np.arange(self.num_worlds) % len(c)]

    def object_pose(self, condition: np.ndarray) -> np.ndarray:
        """[4, 4] object pose for one condition [dx, dy, yaw]."""
        base = self.task.object_placement.copy()
        dx, dy, yaw = condition
        rz = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
        pose = base.copy()
        pose[:3, :3] = rz @ base[:3, :3]
        pose[0, 3] += dx
        pose[1, 3] += dy
        return pose

    def reset(
        self,
        conditions: np.ndarray | None = None,
        object_pose_error: np.ndarray | None = None,
        yaw_error: np.ndarray | None = None,
    ):
        """Put every world at the initial arm configuration with the object at its condition.

        Args:
            conditions: [W, 3] object placements [dx, dy, yaw] (default: the config's, cycled).
            object_pose_error: [W, 3] error [m] added to the object position *given to the planner*
                (the true object is not moved).
            yaw_error: [W] error [rad] added to the object yaw given to the planner.

        The state (:meth:`state`, what the cost and the controllers see) measures the gripper points
        against the grasping posture planned on the true object; the observation
        (:meth:`observation`, what a policy sees) against the one planned on the believed pose.
        """
        W = self.num_worlds
        conditions = self.default_conditions() if conditions is None else np.asarray(conditions, dtype=np.float64)
        if conditions.shape != (W, 3):
            raise WgpsError(f"conditions must be [{W}, 3], got {conditions.shape}")
        q = self.model.joint_q.numpy()
        q[self.arm_coords] = self.initial_q
        q[self.finger_coords] = self.gripper.stroke
        self.grasps, self.true_grasps = [], []
        # [W, 4, 4] world-frame move from the true object pose to the one given to the planner
        self._given_from_true = np.tile(np.eye(4), (W, 1, 1))
        targets = np.zeros((W, N_POINTS, 3))
        believed_targets = np.zeros((W, N_POINTS, 3))
        for w in range(W):
            pose = self.object_pose(conditions[w])
            q[self.object_coords[w] : self.object_coords[w] + 3] = pose[:3, 3]
            q[self.object_coords[w] + 3 : self.object_coords[w] + 7] = quat_from_matrix(pose[:3, :3])
            true = plan_grasp(self.task.object_mesh, pose, self.task.table_top_z, self.gripper, self.free_closing)
            g = true
            dp = np.zeros(3) if object_pose_error is None else np.asarray(object_pose_error[w], dtype=np.float64)
            dyaw = 0.0 if yaw_error is None else float(yaw_error[w])
            if np.any(dp != 0) or dyaw != 0:
                believed = self.object_pose(conditions[w] + np.array([0.0, 0.0, dyaw]))
                believed[:3, 3] += dp
                g = plan_grasp(self.task.object_mesh, believed, self.task.table_top_z, self.gripper, self.free_closing)
                self._given_from_true[w] = believed @ np.linalg.inv(pose)
            self.grasps.append(g)
            self.true_grasps.append(true)
            targets[w] = self.points_at(true.tool_pose[None])[0]
            believed_targets[w] = self.points_at(g.tool_pose[None])[0]
        self.target_points = targets
        self.believed_target_points = believed_targets
        #: Whether any world's planner was given a wrong object pose (then observation() != state()).
        self.misled = not np.array_equal(targets, believed_targets)
        self._targets.assign(targets.astype(np.float32))
        self._believed_targets.assign(believed_targets.astype(np.float32))
        self.model.joint_q.assign(q)
        self.model.joint_qd.zero_()
        for s in (self.state_0, self.state_1):
            s.joint_q.assign(q)
            s.joint_qd.zero_()
            newton.eval_fk(self.model, s.joint_q, s.joint_qd, s)
        self.control.joint_f.zero_()
        self._episode_gains()
        self._set_targets(None, self.gripper.stroke)
        self.t = 0
        self._object_start = self.object_poses()[:, :3]
        return self.state()

    def simulate(self, substeps: int, collide_every: int = 1):
        """Advance one control step of ``substeps`` physics substeps with the current control,
        detecting contacts every ``collide_every`` substeps.

        With ``sim.graph_capture`` the loop's launches are captured into a Warp graph on its second
        call (the first loads the kernels) and replayed after: the same kernels on the same buffers,
        so the same numbers, without the per-launch overhead that dominates at tens of worlds. Every
        input is read from buffers written in place (control, gains, materials), so a replay sees them.
        """
        if self.cfg.sim.graph_capture:
            # The loop swaps the two state buffers: an odd count starts from either, one graph each.
            key = (substeps, collide_every, self.state_0 is self._first_state)
            graph = self._graphs.get(key)
            if graph is not None:
                self._swaps(substeps)
                wp.capture_launch(graph)
            elif key in self._ran_plain:
                with wp.ScopedCapture(device=self.device) as capture:
                    self._substeps(substeps, collide_every)  # records the launches (and the swaps), runs nothing
                self._graphs[key] = capture.graph
                wp.capture_launch(capture.graph)
            else:
                self._ran_plain.add(key)
                self._substeps(substeps, collide_every)
        else:
            self._substeps(substeps, collide_every)
        if self.recorder is not None:
            self.recorder.frame()

    def _swaps(self, substeps: int) -> None:
        """The buffer swaps of :meth:`_substeps` alone (a replayed graph did the work)."""
        if substeps % 2:
            self.state_0, self.state_1 = self.state_1, self.state_0

    def _substeps(self, substeps: int, collide_every: int) -> None:
        dt = self.dt / substeps
        for i in range(substeps):
            self.state_0.clear_forces()
            if i % collide_every == 0:
                self.collide(self.state_0)
            self.solver.step(self.state_0, self.state_1, self.control, self.contacts, dt)
            self.state_0, self.state_1 = self.state_1, self.state_0

    def _compute_gravity(self):
        self.gravity_into(self.state_0, self._gravity)

    def gravity_into(self, state, out: wp.array) -> None:
        """g(q) of the arm at ``state`` into ``out`` [joint dofs] (Newton's inverse dynamics: not
        differentiable, its adjoints are wrong; differentiate g by the chain rule instead)."""
        newton.eval_inverse_dynamics_passive(self.model, state, gravity_force=out, mask=self._arm_mask)

    def collide(self, state):
        """Detect the contacts at ``state``; returns the World's contact set (used by the next steps)."""
        self.collision.collide(state, self.contacts)
        return self.contacts

    def actuate(self, u: np.ndarray | None):
        """Set the joint forces for torques ``u: [W, 7]`` [N m] on top of g(q), clipped to the effort
        limits (``None``: no arm torque, e.g. while position-held); the fingers get their phase's force."""
        if u is None:
            self._u.zero_()
        else:
            u = np.asarray(u, dtype=np.float32)
            if u.shape != (self.num_worlds, DQ):
                raise WgpsError(f"torques must be [{self.num_worlds}, {DQ}], got {u.shape}")
            if not np.isfinite(u).all():
                raise WgpsError(
                    f"non-finite torque command in world(s) {np.flatnonzero(~np.isfinite(u).all(axis=1)).tolist()}"
                )
            self._u.assign(u)
        if self.cfg.sim.gravity_compensation:
            self._compute_gravity()
        self.launch_actuation(self._u, self._gravity, self.control.joint_f, self._finger_f)

    def launch_actuation(self, u: wp.array, gravity: wp.array, joint_f: wp.array, finger_force: float = 0.0) -> None:
        """The actuation kernel (differentiable, records on a ``wp.Tape``): ``joint_f`` = clip(``u``
        [W, 7]) + g(q) from ``gravity`` [joint dofs] for the arm, ``finger_force`` [N] for the fingers."""
        scale = 1.0 if self.cfg.sim.gravity_compensation else 0.0
        wp.launch(
            _actuate,
            dim=(self.num_worlds, DQ),
            inputs=[u, gravity, self._arm_dofs_wp, self._effort_wp, scale, self._finger_dofs_wp, finger_force],
            outputs=[joint_f],
            device=self.device,
        )

    def step(self, u: np.ndarray) -> np.ndarray:
        """Apply torques ``u: [W, 7]`` [N m] (on top of gravity compensation) for one control step."""
        self.actuate(u)
        self.simulate(self.cfg.sim.substeps, self.cfg.sim.collide_every)
        self.t += 1
        return self.state()

    def _check_finite(self, arr: np.ndarray, what: str):
        bad = ~np.isfinite(arr).reshape(arr.shape[0], -1).all(axis=1)
        if bad.any():
            raise SimulationError(
                f"simulation diverged: non-finite {what} in world(s) {np.flatnonzero(bad).tolist()} at control step "
                f"{self.t} (try more sim.substeps / sim.grasp_substeps or a smaller contact kf)"
            )

    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Arm joint positions and velocities, each [W, 7]."""
        q = self.state_0.joint_q.numpy()
        qd = self.state_0.joint_qd.numpy()
        return q[self.arm_coords].astype(np.float64), qd[self.arm_dofs].astype(np.float64)

    def launch_eef_terms(self, state, out: wp.array, believed: bool = False) -> None:
        """The eef terms [W, 18] of ``state`` (body poses and velocities) into ``out``, against the true
        grasping posture (or the ``believed`` one); differentiable."""
        targets = self._believed_targets if believed else self._targets
        wp.launch(
            _eef_state,
            dim=(self.num_worlds, N_POINTS),
            inputs=[state.body_q, state.body_qd, self.model.body_com, self._hand_wp, self._points_wp, targets],
            outputs=[out],
            device=self.device,
        )

    def place_joint_state(self, q: np.ndarray, qd: np.ndarray, state) -> None:
        """Write arm positions ``q`` and velocities ``qd`` [W, 7] into ``state`` (everything else as in
        ``state_0``: object, fingers) and update its body poses by forward kinematics."""
        jq = self.state_0.joint_q.numpy()
        jqd = self.state_0.joint_qd.numpy()
        jq[self.arm_coords] = q
        jqd[self.arm_dofs] = qd
        state.joint_q.assign(jq)
        state.joint_qd.assign(jqd)
        newton.eval_fk(self.model, state.joint_q, state.joint_qd, state)

    def state(self) -> np.ndarray:
        """x: [W, 32] = [q, qdot, eef point errors, their velocities], against the true grasping posture."""
        x = self._joints_and_eef(believed=False)
        self._check_finite(x, "state")
        return x

    def _joints_and_eef(self, believed: bool) -> np.ndarray:
        """[W, 32]: q, qdot, the 3 gripper points minus their (true or believed) targets [m], their velocities."""
        q, qd = self.joint_state()
        self.launch_eef_terms(self.state_0, self._eef, believed=believed)
        return np.concatenate([q, qd, self._eef.numpy().astype(np.float64)], axis=1)

    def observation(self, x: np.ndarray | None = None) -> np.ndarray:
        """o: [W, 32], the state as a policy observes it: eef terms against the *believed* grasping
        posture (see :meth:`reset`). ``x``, the current state if already computed, is returned as it is
        when no world is misled."""
        if not self.misled:
            return self.state() if x is None else x
        return self._joints_and_eef(believed=True)

    def object_poses(self) -> np.ndarray:
        """[W, 7] object position [m] and quaternion (x, y, z, w)."""
        return self.state_0.body_q.numpy()[self.object_body].astype(np.float64)

    def hand_poses(self) -> np.ndarray:
        """[W, 4, 4] grasp-centre (tool) frames in the world."""
        bq = self.state_0.body_q.numpy()[self.hand_body].astype(np.float64)
        out = np.zeros((self.num_worlds, 4, 4))
        for w in range(self.num_worlds):
            m = np.eye(4)
            m[:3, :3] = matrix_from_quat(bq[w, 3:])
            m[:3, 3] = bq[w, :3]
            out[w] = m @ self.tool_in_hand
        return out

    def points_at(self, tool_poses: np.ndarray) -> np.ndarray:
        """[N, 3, 3] the 3 gripper points in the world for tool frames ``tool_poses: [N, 4, 4]``."""
        hands = tool_poses @ np.linalg.inv(self.tool_in_hand)
        return np.einsum("nij,kj->nki", hands, np.c_[self.points_local, np.ones(N_POINTS)])[..., :3]

    def mass_matrix(self) -> np.ndarray:
        """[W, 7, 7] joint-space mass matrix of the arm (armature included) [kg m^2]."""
        m = self.model
        M = wp.zeros(
            (m.articulation_count, m.max_dofs_per_articulation, m.max_dofs_per_articulation),
            dtype=float,
            device=self.device,
        )
        newton.eval_inverse_dynamics_passive(m, self.state_0, mass_matrix=M, mask=self._arm_mask)
        arts = np.flatnonzero(self._is_arm_articulation)
        local = self.arm_dofs[0] - self.arm_dofs[0].min()
        return M.numpy()[arts][:, local][:, :, local].astype(np.float64)

    def gravity_torque(self) -> np.ndarray:
        """[W, 7] g(q), the arm torque that holds the current configuration static [N m]."""
        self._compute_gravity()
        return self._gravity.numpy()[self.arm_dofs].astype(np.float64)

    # -- arm placement -----------------------------------------------------------------------

    def set_object_colours(self, rgb: np.ndarray | None) -> None:
        """Draw each world's object in ``rgb: [W, 3]`` (sRGB in [0, 1]) in :meth:`render`; a NaN row or None:
        its own colour."""
        if self._object_colours is None:
            body = self.model.shape_body.numpy()
            self._object_shapes = np.flatnonzero(np.isin(body, self.object_body))
            # object_body rises with the world index: a shape's world is its body's rank
            self._object_shape_world = np.searchsorted(self.object_body, body[self._object_shapes])
            self._object_colours = self.model.shape_color.numpy().copy()  # on the CPU .numpy() is a view
        colours = self._object_colours.copy()
        if rgb is not None:
            rgb = np.asarray(rgb, dtype=np.float32)
            if rgb.shape != (self.num_worlds, 3):
                raise WgpsError(f"object colours must be [{self.num_worlds}, 3], got {rgb.shape}")
            shape_rgb = rgb[self._object_shape_world]
            given = np.isfinite(shape_rgb).all(axis=1)
            colours[self._object_shapes[given]] = shape_rgb[given]
        self.model.shape_color.assign(colours)  # the renderer reads this array in place

    def set_arm(self, q_arm: np.ndarray, finger_q: float | None = None):
        """Teleport the arms to ``q_arm: [W, 7]`` at rest (objects untouched)."""
        q = self.state_0.joint_q.numpy()
        q[self.arm_coords] = q_arm
        if finger_q is not None:
            q[self.finger_coords] = finger_q
        qd = self.state_0.joint_qd.numpy()
        qd[self.arm_dofs] = 0.0
        qd[self.finger_dofs] = 0.0
        for s in (self.state_0, self.state_1):
            s.joint_q.assign(q)
            s.joint_qd.assign(qd)
            newton.eval_fk(self.model, s.joint_q, s.joint_qd, s)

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

    # -- grasp -------------------------------------------------------------------------------

    def grasp(self) -> GraspOutcome:
        """Close the gripper, return the arm to its initial configuration, and judge each world."""
        cfg = self.cfg.grasp
        hands = self.hand_poses()
        reach = hands[:, :3, 3] - np.stack([t.tool_pose[:3, 3] for t in self.true_grasps])
        # The reach's horizontal part along the fingers' closing direction (which closing can take up, by
        # pushing the part between the fingers) and square to it (which it cannot).
        closing = hands[:, :2, 1] / np.maximum(np.linalg.norm(hands[:, :2, 1], axis=1, keepdims=True), 1e-9)
        reach_closing = np.abs(np.sum(reach[:, :2] * closing, axis=1))
        reach_lateral = np.abs(reach[:, 0] * closing[:, 1] - reach[:, 1] * closing[:, 0])
        pushed = np.linalg.norm((self.object_poses()[:, :3] - self._object_start)[:, :2], axis=1)
        q_now, _ = self.joint_state()
        # [K, W, 7] arm targets: (a descent,) held while closing, then a cosine blend back to the initial
        # configuration.
        descending = np.empty((0, *q_now.shape))
        if cfg.descend:
            q_low = self._descended(q_now)
            if not np.array_equal(q_low, q_now):  # where no world descends, the routine closes at once
                descending = q_now + _cosine_blend(cfg.descend_steps, cfg.descend_steps) * (q_low - q_now)
                q_now = q_low
        closing = np.broadcast_to(q_now, (cfg.close_steps, *q_now.shape))
        back = _cosine_blend(cfg.return_steps, cfg.return_steps + cfg.hold_steps)
        returning = q_now + back * (self.initial_q - q_now)
        g = self.cfg.gripper
        # Held open on the way down: closing during the descent left the jaw 5 mm high on a washer.
        first_grip = -g.grip_force if len(descending) else g.grip_force
        if cfg.solver == "mujoco":
            if self._mujoco is None:
                from wgps.grasp.mujoco_routine import MujocoGraspRoutine

                self._mujoco = MujocoGraspRoutine(self, cfg.mujoco_substeps, cfg.mujoco_timeconst)
            routine = self._mujoco

            def grip(force: float) -> None:  # [N] per finger, > 0 closes
                routine.set_gains(cfg.arm_kp, cfg.arm_kd, g.finger_kd, force)

            grip(first_grip)
            routine.load(self)
            run = self._grasp_on_mujoco
        else:
            self._set_gains(cfg.arm_kp, cfg.arm_kd, 0.0, g.finger_kd)
            self.model.shape_material_kf.fill_(self.cfg.sim.contact_kf)

            def grip(force: float) -> None:
                self._finger_f = -force

            grip(first_grip)
            run = self._grasp_on_featherstone
        if len(descending):
            run(descending)
            grip(g.grip_force)
        held_0 = run(closing)
        self._check_finite(self.state_0.joint_q.numpy()[None], "joint positions")
        run(returning)
        self._check_finite(self.state_0.joint_q.numpy()[None], "joint positions")
        held_1 = self._object_in_tool()
        lift = self._object_bottom() - self.task.table_top_z
        offset = np.linalg.norm(held_1, axis=1)
        slip = np.linalg.norm(held_1 - held_0, axis=1)
        success = (lift > cfg.min_lift) & (offset < cfg.max_offset)
        closed_offset = np.linalg.norm(held_0, axis=1)
        in_hand = closed_offset < cfg.max_offset
        reason = np.where(
            success,
            "held",
            np.where(
                in_hand,
                np.where(offset < cfg.max_offset, "slipped", "dropped on return"),
                np.where(pushed > PUSHED_AWAY, "pushed away", "missed"),
            ),
        )
        self._episode_gains()
        return GraspOutcome(
            success=success,
            lift=lift,
            offset=offset,
            slip=slip,
            reach_xy=np.linalg.norm(reach[:, :2], axis=1),
            reach_z=reach[:, 2],
            reach_closing=reach_closing,
            reach_lateral=reach_lateral,
            pushed=pushed,
            closed_offset=closed_offset,
            reason=reason.astype(object),
        )

    def _descended(self, q_arm: np.ndarray) -> np.ndarray:
        """[W, 7] arm configurations with each tool frame at ``q_arm: [W, 7]`` levelled (approach straight down,
        the closing direction's yaw kept) and lowered along the world's z to its (believed) grasping posture's
        height, where it ended above that height by at most ``grasp.descend_max``; elsewhere, and where the
        IK cannot reach it, ``q_arm``."""
        from wgps.ik import tool_ik

        tools = self.hand_poses()
        grasp_z = np.array([g.tool_pose[2, 3] for g in self.grasps])
        above = tools[:, 2, 3] - grasp_z
        high = (above > 0.0) & (above <= self.cfg.grasp.descend_max)
        # The jaw levelled: a tilt of 10 deg puts one fingertip 5 mm above the other across a 6 cm part,
        # more than a washer is tall. The closing direction keeps its yaw.
        closing = tools[:, :3, 1].copy()
        closing[:, 2] = 0.0
        closing /= np.linalg.norm(closing, axis=1, keepdims=True)
        approach = np.broadcast_to([0.0, 0.0, -1.0], closing.shape)
        tools[:, :3, 0] = np.cross(closing, approach)
        tools[:, :3, 1] = closing
        tools[:, :3, 2] = approach
        tools[:, 2, 3] = grasp_z
        # A jaw that ended at or below the grasp centre stays as it is: its fingertips are lower than
        # planned, and levelling it there swung a finger against a tall cylinder (2 of 20 trials lost).
        # One that ended far above did not reach the part: the routine finishes an approach, it does not
        # make one. A pose out of reach closes where it is. (Each IK problem is solved on its own, so
        # solving only these worlds' gives them the same configurations.)
        q_low = q_arm.copy()
        if high.any():
            q_high, reached = tool_ik(self, tools[high], q_init=q_arm[high])
            q_low[np.flatnonzero(high)[reached]] = q_high[reached]
        return q_low

    def _grasp_on_featherstone(self, arm_targets: np.ndarray) -> np.ndarray:
        """Step the grasp routine towards ``arm_targets: [K, W, 7]`` [rad] on the episode's solver;
        returns the object in the tool frame [W, 3] at the end."""
        for targets in arm_targets:
            self._set_targets(targets, 0.0)
            self.actuate(None)
            self.simulate(self.cfg.sim.grasp_substeps)
        return self._object_in_tool()

    def _grasp_on_mujoco(self, arm_targets: np.ndarray) -> np.ndarray:
        """The same on MuJoCo (:mod:`wgps.grasp.mujoco_routine`); the Newton state follows each step
        when recording, else at the end."""
        routine = self._mujoco
        for targets in arm_targets:
            routine.step(targets)
            if self.recorder is not None:
                routine.store(self)
                self.recorder.frame()
        routine.store(self)
        return self._object_in_tool()

    def _object_in_tool(self) -> np.ndarray:
        """[W, 3] object centre in the tool frame [m]."""
        tools = self.hand_poses()
        obj = self.object_poses()
        centre = self.task.object_mesh.bounds.mean(axis=0)
        out = np.zeros((self.num_worlds, 3))
        for w in range(self.num_worlds):
            r = matrix_from_quat(obj[w, 3:])
            c = obj[w, :3] + r @ centre
            out[w] = (np.linalg.inv(tools[w]) @ np.r_[c, 1.0])[:3]
        return out

    def _object_bottom(self) -> np.ndarray:
        obj = self.object_poses()
        hull = self.task.object_mesh.convex_hull.vertices
        return np.array([(hull @ matrix_from_quat(o[3:]).T + o[:3])[:, 2].min() for o in obj])

    # -- rendering ---------------------------------------------------------------------------

    def render(self, object_at_given_pose: bool = False) -> np.ndarray:
        """[W, H, W_px, 3] uint8 RGB images of each world from the scene's fixed camera.

        ``object_at_given_pose``: draw each world's object moved by the error of the pose given to the
        planner (:meth:`reset`), as if it stood where the planner was told, carried along when it moves;
        the simulation is untouched. An image that agrees with the wrong pose: the control that shows
        whether a policy's tolerance of that error comes from what it sees.
        """
        from newton.sensors import SensorCamera

        cam = self.task.camera
        cc = self.cfg.camera
        if self._camera is None:
            # A light grey backdrop (the default is black) so the dark robot stands out.
            sensor = SensorCamera(self.model, default_clear_data=SensorCamera.ClearData(clear_color=0xFFB4B4B4))
            light = wp.vec3f(*self.task.light_direction.astype(np.float32))
            sensor.create_default_light(enable_shadows=cc.shadows, direction=light)
            sensor.default_render_config.enable_shadows = cc.shadows
            rays = SensorCamera.compute_camera_rays_pinhole(
                cc.width, cc.height, camera_fov=cam.vertical_fov, device=self.device
            )
            pose = to_wp_transform(cam.camera_to_world)
            transforms = wp.array([pose] * self.num_worlds, dtype=wp.transformf, device=self.device)
            image = sensor.allocate_image_color(self.num_worlds, cc.width, cc.height)
            self._camera = (sensor, rays, transforms, image)
        sensor, rays, transforms, image = self._camera
        true_body_q = None
        if object_at_given_pose and self.misled:
            true_body_q = wp.clone(self.state_0.body_q)
            body_q = true_body_q.numpy().copy()  # on the CPU numpy() is a view of the clone
            for w, b in enumerate(self.object_body):
                m = np.eye(4)
                m[:3, :3], m[:3, 3] = matrix_from_quat(body_q[b, 3:].astype(np.float64)), body_q[b, :3]
                m = self._given_from_true[w] @ m
                body_q[b, :3], body_q[b, 3:] = m[:3, 3], quat_from_matrix(m[:3, :3])
            self.state_0.body_q.assign(body_q)
        try:
            self.model.bvh_refit_shapes(self.state_0)
            sensor.update(self.state_0, transforms, rays, color_image=image)
        finally:
            if true_body_q is not None:
                wp.copy(self.state_0.body_q, true_body_q)
        rgba = image.numpy().view(np.uint8).reshape(self.num_worlds, cc.height, cc.width, 4)
        return np.ascontiguousarray(rgba[..., :3])


def camera_depth_direction(task: TaskScene) -> np.ndarray:
    """[3] the stage camera's viewing direction in the table plane (unit, z = 0), turned to the planner's
    preferred side: an image places a part worst along it, so grasp.free_closing = "camera_depth" closes
    along it."""
    from wgps.grasp.planner import PREFERRED_CLOSING

    view = -np.asarray(task.camera.camera_to_world, dtype=np.float64)[:3, 2]  # a USD camera looks along -z
    flat = np.array([view[0], view[1], 0.0])
    n = np.linalg.norm(flat)
    if n < 0.1:  # within ~6 degrees of straight down: no depth direction in the plane to speak of
        raise WgpsError(
            f"{task.path}: camera {task.camera.prim_path} looks straight down, so it has no depth direction in the "
            f"table plane; use --grasp.free_closing preferred"
        )
    flat /= n
    return -flat if flat @ PREFERRED_CLOSING < 0 else flat


def _check_resolution(task: TaskScene, cfg: WorldConfig) -> None:
    """The images are rendered at ``cfg.camera``'s size: a stage camera declaring another is an error."""
    cam, cc = task.camera, cfg.camera
    if cam.width is None or (cam.width, cam.height) == (cc.width, cc.height):
        return
    raise SceneError(
        f"{task.path}: camera {cam.prim_path} declares wgps:resolution {cam.width}x{cam.height} but the config "
        f"renders {cc.width}x{cc.height} (camera.width x camera.height); run with --camera.width {cam.width} "
        f"--camera.height {cam.height}, or change the stage's wgps:resolution to ({cc.width}, {cc.height})"
    )


def _device_available(name: str) -> bool:
    try:
        wp.get_device(name)
        return True
    except Exception:  # noqa: BLE001 -- Warp raises a bare Exception for an unknown device
        return False
