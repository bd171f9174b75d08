"""The grasp routine (close, return, hold) on MuJoCo's CPU solver.

The routine after an episode is never differentiated, so it may run on a solver other than the
episode's. Featherstone's regularised friction has no stiction: a held part creeps at about W / kf
and small or light parts fall out (docs/world.md). MuJoCo's soft-constraint contacts (elliptic cones,
torsional friction, several contact points per pair) hold a part without creep, at 8 substeps where
Featherstone needs 64.

Newton converts the World's model to a MuJoCo model once (``SolverMuJoCo`` with the native CPU
backend, which builds its single template world); each of the W worlds then gets its own ``MjData``,
stepped by MuJoCo's C ``mj_step``. States cross by the solver's own joint and body maps: hinge and
slide coordinates are equal in both; the object's free joint goes from Newton's [position, quat xyzw]
and [COM velocity, angular velocity] in the world frame to MuJoCo's [position, quat wxyz] and
[origin velocity in the world frame, angular velocity in the body frame], and back.
"""

from __future__ import annotations

import mujoco
import newton
import numpy as np
from newton.solvers import SolverMuJoCo

from wgps.errors import WgpsError
from wgps.transforms import matrix_from_quat

#: MuJoCo's contact settings for holding parts: elliptic friction cones with impratio 10 (stiff
#: tangential constraints, no creep), condim 4 (torsional friction: a part held at one point per finger
#: does not spin about the finger axis), several contact points per convex pair (a flat finger on a
#: cylinder is a line, not a point).
_CONE_ELLIPTIC = 1
_IMPRATIO = 10.0
_CONDIM = 4


class MujocoGraspRoutine:
    """The grasp routine of a :class:`~wgps.world.stepper.Stepper`'s worlds on MuJoCo.

    Args:
        world: the stepper (a World) whose model is converted (its first world is the template; every world of a
            World holds the same task).
        substeps: physics substeps per control step.
        timeconst: contact time constant [s] (MuJoCo's solref; at least two substeps, which the config checks).
    """

    def __init__(self, world, substeps: int, timeconst: float):
        dt = world.dt / substeps
        solver = SolverMuJoCo(
            world.model,
            use_mujoco_cpu=True,
            separate_worlds=True,
            solver="newton",
            cone="elliptic",
            impratio=_IMPRATIO,
            enable_multiccd=True,
        )
        m = solver.mj_model
        m.opt.timestep = dt
        m.opt.cone = _CONE_ELLIPTIC
        # Newton's detection gap would make every contact inside it inactive in MuJoCo.
        m.geom_gap[:] = 0.0
        m.geom_margin[:] = 0.0
        m.geom_solref[:] = [timeconst, 1.0]
        m.geom_condim[:] = _CONDIM
        self.model = m
        self.substeps = substeps
        mj_body = solver.mjc_body_to_newton.numpy()[0]
        mj_joint = solver.mjc_jnt_to_newton_jnt.numpy()[0]
        self._mj_body = mj_body
        # World 0's indices: world w's Newton indices are offset by w times the per-world counts.
        obj_body = int(world.object_body[0])
        q_start = world.model.joint_q_start.numpy()
        qd_start = world.model.joint_qd_start.numpy()
        self._hinges: list[tuple[int, int, int, int]] = []  # (mj qpos, mj dof, newton coord, newton dof)
        for j in range(m.njnt):
            nj = int(mj_joint[j])
            if m.jnt_type[j] == int(mujoco.mjtJoint.mjJNT_FREE):
                self._free = (int(m.jnt_qposadr[j]), int(m.jnt_dofadr[j]), int(q_start[nj]), int(qd_start[nj]))
                xp = world.model.joint_X_p.numpy()[nj]
                xc = world.model.joint_X_c.numpy()[nj]
                identity = np.array([0, 0, 0, 0, 0, 0, 1.0])
                if not (np.allclose(xp, identity) and np.allclose(xc, identity)):
                    raise WgpsError("the object's free joint has offset anchors; the MuJoCo grasp routine needs none")
            elif m.jnt_type[j] in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
                self._hinges.append((int(m.jnt_qposadr[j]), int(m.jnt_dofadr[j]), int(q_start[nj]), int(qd_start[nj])))
            else:
                raise WgpsError(f"the MuJoCo grasp routine does not map joint type {m.jnt_type[j]}")
        self._nq = world.coords_per_world
        self._nqd = world.dofs_per_world
        self._com = world.model.body_com.numpy()[obj_body].astype(np.float64)
        # Actuators (one per joint) in the order of the World's arm and finger coordinates.
        mj_joint_of_coord = {int(q_start[mj_joint[j]]): j for j in range(m.njnt)}
        act_of_joint = {int(m.actuator_trnid[a, 0]): a for a in range(m.nu)}
        arm_joints = [mj_joint_of_coord[int(c)] for c in world.arm_coords[0]]
        finger_joints = [mj_joint_of_coord[int(c)] for c in world.finger_coords[0]]
        self._arm_act = np.array([act_of_joint[j] for j in arm_joints])
        self._finger_act = np.array([act_of_joint[j] for j in finger_joints])
        self._finger_dof = np.array([m.jnt_dofadr[j] for j in finger_joints])
        self._arm_dof = np.array([m.jnt_dofadr[j] for j in arm_joints])
        self.data = [mujoco.MjData(m) for _ in range(world.num_worlds)]

    def set_gains(self, arm_kp: float, arm_kd: float, finger_kd: float, grip_force: float) -> None:
        """The routine's drives: the arm position-held (kp [N m/rad], kd [N m s/rad]), the fingers
        force-closed by ``grip_force`` [N] each against damping ``finger_kd`` [N s/m]."""
        m = self.model
        for acts, kp, kd in ((self._arm_act, arm_kp, arm_kd), (self._finger_act, 0.0, finger_kd)):
            m.actuator_gainprm[acts, 0] = kp
            m.actuator_biasprm[acts, 0] = 0.0
            m.actuator_biasprm[acts, 1] = -kp
            m.actuator_biasprm[acts, 2] = -kd
        for d in self.data:
            d.qfrc_applied[:] = 0.0
            d.qfrc_applied[self._finger_dof] = -grip_force
            d.ctrl[self._finger_act] = 0.0

    def torque_drives(self, finger_kp: float, finger_kd: float) -> None:
        """The episode's drives: the arm torque-controlled (``ctrl`` is its torque [N m]), the fingers held
        at their ``ctrl`` position by a PD drive (``finger_kp`` [N/m], ``finger_kd`` [N s/m])."""
        m = self.model
        m.actuator_gainprm[self._arm_act, 0] = 1.0
        m.actuator_biasprm[self._arm_act, :3] = 0.0
        m.actuator_gainprm[self._finger_act, 0] = finger_kp
        m.actuator_biasprm[self._finger_act, :3] = [0.0, -finger_kp, -finger_kd]
        for d in self.data:
            d.qfrc_applied[:] = 0.0

    def step_jacobians(
        self, w: int, arm_torque: np.ndarray, eps: float, centered: bool
    ) -> tuple[np.ndarray, np.ndarray]:
        """World ``w``'s Jacobians of one control step under :meth:`torque_drives`, the arm's torque
        ``arm_torque: [7]`` [N m] on top of its bias forces and the fingers held where they are: A [14, 14]
        over the arm's (q, qdot) and B [14, 7] over its torques, from MuJoCo's finite differences
        (``mjd_transitionFD``, step ``eps``, one-sided or ``centered``) of each substep, chained. The world
        steps on."""
        m, d = self.model, self.data[w]
        rows = np.concatenate([self._arm_dof, m.nv + self._arm_dof])
        n = 2 * m.nv + m.na
        A, B = np.zeros((n, n)), np.zeros((n, m.nu))
        A_step, B_step = np.eye(n), np.zeros((n, m.nu))
        d.ctrl[self._arm_act] = arm_torque
        d.ctrl[self._finger_act] = d.qpos[[m.jnt_qposadr[m.dof_jntid[v]] for v in self._finger_dof]]
        for _ in range(self.substeps):
            # The bias forces held over a substep, as the episode's g(q) is held over its control step.
            d.qfrc_applied[self._arm_dof] = d.qfrc_bias[self._arm_dof]
            mujoco.mjd_transitionFD(m, d, eps, centered, A, B, None, None)
            A_step, B_step = A @ A_step, A @ B_step + B
            mujoco.mj_step(m, d)
        return A_step[np.ix_(rows, rows)], B_step[np.ix_(rows, self._arm_act)]

    def load(self, world) -> None:
        """Every world's state from the World's Newton state."""
        q = world.state_0.joint_q.numpy().astype(np.float64)
        qd = world.state_0.joint_qd.numpy().astype(np.float64)
        qa, va, qn, vn = self._free
        for w, d in enumerate(self.data):
            oq, ov = w * self._nq, w * self._nqd
            for mq, mv, nq, nv in self._hinges:
                d.qpos[mq] = q[oq + nq]
                d.qvel[mv] = qd[ov + nv]
            pos, quat = q[oq + qn : oq + qn + 3], q[oq + qn + 3 : oq + qn + 7]
            v_com, omega = qd[ov + vn : ov + vn + 3], qd[ov + vn + 3 : ov + vn + 6]
            rot = matrix_from_quat(quat)
            d.qpos[qa : qa + 3] = pos
            d.qpos[qa + 3 : qa + 7] = [quat[3], quat[0], quat[1], quat[2]]
            d.qvel[va : va + 3] = v_com - np.cross(omega, rot @ self._com)
            d.qvel[va + 3 : va + 6] = rot.T @ omega
            d.qacc_warmstart[:] = 0.0
            mujoco.mj_forward(self.model, d)

    def step(self, arm_targets: np.ndarray) -> None:
        """One control step of every world towards ``arm_targets: [W, 7]`` [rad]."""
        for w, d in enumerate(self.data):
            d.ctrl[self._arm_act] = arm_targets[w]
            for _ in range(self.substeps):
                # The arm's bias forces (gravity, Coriolis) of the last substep compensated, as g(q) is in
                # the episode (body_gravcomp would need a recompiled model).
                d.qfrc_applied[self._arm_dof] = d.qfrc_bias[self._arm_dof]
                mujoco.mj_step(self.model, d)
            if not np.isfinite(d.qpos).all():
                raise WgpsError(f"the MuJoCo grasp routine diverged in world {w}")

    def store(self, world) -> None:
        """The World's Newton state (both buffers, body poses by forward kinematics) from every world."""
        q = world.state_0.joint_q.numpy()
        qd = world.state_0.joint_qd.numpy()
        qa, va, qn, vn = self._free
        for w, d in enumerate(self.data):
            oq, ov = w * self._nq, w * self._nqd
            for mq, mv, nq, nv in self._hinges:
                q[oq + nq] = d.qpos[mq]
                qd[ov + nv] = d.qvel[mv]
            wxyz = d.qpos[qa + 3 : qa + 7]
            quat = np.array([wxyz[1], wxyz[2], wxyz[3], wxyz[0]])
            rot = matrix_from_quat(quat)
            omega = rot @ d.qvel[va + 3 : va + 6]
            q[oq + qn : oq + qn + 3] = d.qpos[qa : qa + 3]
            q[oq + qn + 3 : oq + qn + 7] = quat
            qd[ov + vn : ov + vn + 3] = d.qvel[va : va + 3] + np.cross(omega, rot @ self._com)
            qd[ov + vn + 3 : ov + vn + 6] = omega
        for s in (world.state_0, world.state_1):
            s.joint_q.assign(q)
            s.joint_qd.assign(qd)
            newton.eval_fk(world.model, s.joint_q, s.joint_qd, s)

    def body_poses(self, w: int) -> np.ndarray:
        """[bodies per world, 7] MuJoCo's body poses of world ``w`` in Newton's body order (position,
        quat xyzw), for checking the maps."""
        d = self.data[w]
        mine = self._mj_body >= 0
        out = np.zeros((int(self._mj_body.max()) + 1, 7))
        out[self._mj_body[mine]] = np.concatenate([d.xpos, d.xquat[:, [1, 2, 3, 0]]], axis=1)[mine]
        return out
