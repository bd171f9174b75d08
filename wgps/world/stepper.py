"""Stepping the W worlds: reset, torques in, state out, and the surface that linearises the step.

Every array crossing this module's boundary is numpy, world-major: ``[W, ...]``. A single world
is the case W = 1. The state vector of world w is::

    x[w] = [q (7) [rad], qdot (7) [rad/s], eef points - target points (9) [m], their velocities (9) [m/s]]

The 3 end-effector points are fixed in the gripper frame: one on the approach axis behind the
grasp centre, two across the fingers; the target points are the same 3 points at the grasping
posture.
"""

from __future__ import annotations

import newton
import numpy as np
import warp as wp

from wgps.config import WorldConfig
from wgps.errors import SimulationError, WgpsError
from wgps.grasp.planner import GraspPosture, plan_grasp
from wgps.scene.stage import TaskScene
from wgps.transforms import matrix_from_quat, placed_pose, quat_from_matrix
from wgps.world import kernels
from wgps.world.builder import Template, WorldModel

DQ = 7  # arm joints
DX = 32  # state dimension
N_POINTS = 3


def random_conditions(n: int, spread: float, rng: np.random.Generator) -> np.ndarray:
    """[n, 3] random placements [dx, dy, yaw]: offsets up to ``spread`` m in x and y, any yaw in [0, pi)."""
    c = np.zeros((n, 3))
    c[:, :2] = rng.uniform(-spread, spread, (n, 2))
    c[:, 2] = rng.uniform(0.0, np.pi, n)
    return c


class Stepper(WorldModel):
    """The episode on a :class:`~wgps.world.builder.WorldModel`: Featherstone, the collision pipeline,
    two state buffers and the control; built at the reset state (arguments as the WorldModel's).

    Besides the episode (:meth:`reset`, :meth:`step`, :meth:`state`, :meth:`observation`) it offers the
    surface that linearises its step (:mod:`wgps.dynamics.analytic`): :meth:`place_joint_state`,
    :meth:`collide`, :meth:`gravity_into`, :meth:`launch_actuation`, :meth:`launch_eef_terms`,
    :meth:`actuate` and :meth:`simulate`; and the drives a routine after the episode sets
    (:meth:`set_gains`, :meth:`set_targets`, :attr:`finger_force`, :meth:`episode_gains`).
    """

    def __init__(
        self,
        cfg: WorldConfig,
        num_worlds: int = 1,
        task: TaskScene | None = None,
        requires_grad: bool = False,
        _template: Template | None = None,
    ):
        super().__init__(cfg, num_worlds, task, requires_grad, _template)
        W = self.num_worlds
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
        #: [N] joint force on each finger that :meth:`actuate` applies (< 0 closes); 0 in the episode.
        self.finger_force = 0.0
        self.episode_gains()
        self.t = 0
        self.grasps: list[GraspPosture] = []
        #: Optional :class:`wgps.recording.Recorder` that logs a frame after every control step.
        self.recorder = None
        self.reset()

    # -- gains per phase ---------------------------------------------------------------------

    def set_gains(self, arm_ke: float, arm_kd: float, finger_ke: float, finger_kd: float):
        """The joint drives' stiffness and damping of the arm and of the fingers."""
        ke = self.model.joint_target_ke.numpy()
        kd = self.model.joint_target_kd.numpy()
        ke[self.arm_dofs.reshape(-1)] = arm_ke
        kd[self.arm_dofs.reshape(-1)] = arm_kd
        ke[self.finger_dofs.reshape(-1)] = finger_ke
        kd[self.finger_dofs.reshape(-1)] = finger_kd
        self.model.joint_target_ke.assign(ke)
        self.model.joint_target_kd.assign(kd)

    def episode_gains(self):
        """Episode: arm torque-controlled (zero gains), fingers held open by a PD drive."""
        g = self.cfg.gripper
        self.set_gains(0.0, 0.0, g.finger_kp, g.finger_kd)
        self.finger_force = 0.0
        self.model.shape_material_kf.fill_(self.cfg.sim.episode_contact_kf)

    def set_targets(self, arm_q: np.ndarray | None, finger_q: float):
        """The drives' position targets: the arms at ``arm_q: [W, 7]`` [rad] (None: kept), the fingers at
        ``finger_q`` [m]; velocity targets zero."""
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
        return placed_pose(self.task.object_placement, condition)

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
        #: [W, 4, 4] world-frame move from the true object pose to the one given to the planner
        self.given_from_true = np.tile(np.eye(4), (W, 1, 1))
        targets = np.zeros((W, N_POINTS, 3))
        believed_targets = np.zeros((W, N_POINTS, 3))
        for w in range(W):
            pose = self.object_pose(conditions[w])
            q[self.object_coords[w] : self.object_coords[w] + 3] = pose[:3, 3]
            q[self.object_coords[w] + 3 : self.object_coords[w] + 7] = quat_from_matrix(pose[:3, :3])
            true = plan_grasp(self.task.object_mesh, pose, self.task.table_top_z, self.gripper)
            g = true
            dp = np.zeros(3) if object_pose_error is None else np.asarray(object_pose_error[w], dtype=np.float64)
            dyaw = 0.0 if yaw_error is None else float(yaw_error[w])
            if np.any(dp != 0) or dyaw != 0:
                believed = self.object_pose(conditions[w] + np.array([0.0, 0.0, dyaw]))
                believed[:3, 3] += dp
                g = plan_grasp(self.task.object_mesh, believed, self.task.table_top_z, self.gripper)
                self.given_from_true[w] = believed @ np.linalg.inv(pose)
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
        self.episode_gains()
        self.set_targets(None, self.gripper.stroke)
        self.t = 0
        #: [W, 7] the objects' poses at the reset: position [m], quaternion (x, y, z, w)
        self.object_start = self.object_poses()
        return self.state()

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

    def step(self, u: np.ndarray) -> np.ndarray:
        """Apply torques ``u: [W, 7]`` [N m] (on top of gravity compensation) for one control step."""
        self.actuate(u)
        self.simulate(self.cfg.sim.substeps, self.cfg.sim.collide_every)
        self.t += 1
        return self.state()

    # -- physics -----------------------------------------------------------------------------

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
        limits (``None``: no arm torque, e.g. while position-held); the fingers get :attr:`finger_force`."""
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
        self.launch_actuation(self._u, self._gravity, self.control.joint_f, self.finger_force)

    def launch_actuation(self, u: wp.array, gravity: wp.array, joint_f: wp.array, finger_force: float = 0.0) -> None:
        """The actuation kernel (differentiable, records on a ``wp.Tape``): ``joint_f`` = clip(``u``
        [W, 7]) + g(q) from ``gravity`` [joint dofs] for the arm, ``finger_force`` [N] for the fingers."""
        scale = 1.0 if self.cfg.sim.gravity_compensation else 0.0
        wp.launch(
            kernels.actuate,
            dim=(self.num_worlds, DQ),
            inputs=[u, gravity, self._arm_dofs_wp, self._effort_wp, scale, self._finger_dofs_wp, finger_force],
            outputs=[joint_f],
            device=self.device,
        )

    def launch_eef_terms(self, state, out: wp.array, believed: bool = False) -> None:
        """The eef terms [W, 18] of ``state`` (body poses and velocities) into ``out``, against the true
        grasping posture (or the ``believed`` one); differentiable."""
        targets = self._believed_targets if believed else self._targets
        wp.launch(
            kernels.eef_state,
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

    # -- reading the state -------------------------------------------------------------------

    def check_finite(self, arr: np.ndarray, what: str):
        """Raise :class:`SimulationError` naming the worlds of ``arr: [W, ...]`` that hold a non-finite value."""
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

    def state(self) -> np.ndarray:
        """x: [W, 32] = [q, qdot, eef point errors, their velocities], against the true grasping posture."""
        x = self._joints_and_eef(believed=False)
        self.check_finite(x, "state")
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
