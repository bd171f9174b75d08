"""Analytic linearisation from Newton's differentiable step (``wp.Tape`` through Featherstone).

All time steps are linearised at once: the trajectory's T - 1 (state, torque) pairs are the
T - 1 worlds of one model, one control step (all its substeps, torque held) is recorded on a
tape, and each backward pass seeds one output row in every world, so a whole trajectory costs 14
backward passes through the solver, plus 18 cheap ones through forward kinematics for the
end-effector rows (chain rule: the eef points and their velocities are functions of the next
joint state).

Featherstone keeps its mass-matrix buffers on the solver instance and each substep overwrites
them, which corrupts gradients over several substeps (measured; docs/world.md): the tape uses one solver
instance per substep. Contacts are detected once at the start of the control step (outside the
tape) and then act through the contact force, so gradients flow through penetration depth with
the contact frame frozen.

``mode = "fd"`` gives one-sided finite differences of the same step instead, every perturbation a
world of one model (one forward pass); it stays usable where the tape is not (e.g. a solver
without gradients), but is wrong within ~0.05 rad of a joint limit (stiff limit penalty).
"""

from __future__ import annotations

import sys

import newton
import numpy as np
import warp as wp

from wgps.config import WorldConfig
from wgps.dynamics.base import Dynamics, DynamicsError, LinearDynamics, residual_covariance
from wgps.errors import SimulationError
from wgps.samples import Samples
from wgps.world import DQ, DX, World

DU = DQ

JACOBIAN_LIMIT = 1e5
"""Largest believable |entry| of a step Jacobian. In contact the tape's Jacobians reach a few
hundred; past a few steps of deep finger contact the reverse pass through the stiff contact force
can diverge (1e11 to inf measured while the forward step stayed finite). Such a step is linearised
again by finite differences of the forward step; only where those diverge too does it take its
nearest believable neighbour's Jacobian."""

FD_POINTS = 4
"""Diverged steps linearised by finite differences together: a replica of FD_POINTS x 22 worlds,
built on a World's first divergence (most fits never need it)."""


@wp.kernel
def _gather_joint_state(
    joint_q: wp.array[float],
    joint_qd: wp.array[float],
    coords: wp.array2d[int],
    dofs: wp.array2d[int],
    out: wp.array2d[float],
):
    w, j = wp.tid()
    out[w, j] = joint_q[coords[w, j]]
    out[w, DQ + j] = joint_qd[dofs[w, j]]


@wp.kernel
def _seed_row(row: int, grad: wp.array2d[float]):
    w = wp.tid()
    grad[w, row] = 1.0


def diverged_steps(F: np.ndarray) -> np.ndarray:
    """Indices [K] of the steps of F [T-1, dX, dX+dU] whose Jacobian is non-finite or above JACOBIAN_LIMIT."""
    return np.flatnonzero(~(np.abs(F).max(axis=(1, 2)) <= JACOBIAN_LIMIT))  # NaN compares False


def repair_diverged_steps(F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(F, bad): F [T-1, dX, dX+dU] with each diverged step (:func:`diverged_steps`) replaced by the
    nearest good step in time, and the indices [K] of the replaced steps."""
    bad = diverged_steps(F)
    good = np.ones(len(F), dtype=bool)
    good[bad] = False
    if len(bad) == 0:
        return F, bad
    if len(bad) == len(F):
        raise DynamicsError("every step's Jacobian from the tape diverged (non-finite or above JACOBIAN_LIMIT)")
    ok = np.flatnonzero(good)
    F = F.copy()
    F[bad] = F[ok[np.abs(bad[:, None] - ok[None, :]).argmin(axis=1)]]
    return F, bad


class StepLinearizer:
    """Jacobians of one control step at many (x, u) points, as worlds of one Newton model.

    Args:
        world: the World whose step is linearised; its :meth:`~wgps.world.World.replica` holds the points.
        num_points: how many (x, u) points are linearised together (T - 1 for a trajectory).
        mode: ``"tape"`` (reverse mode through ``wp.Tape``) or ``"fd"`` (one-sided differences).
        fd_eps: perturbation of the ``"fd"`` mode [rad, rad/s, N m].
    """

    def __init__(self, world: World, num_points: int, mode: str = "tape", fd_eps: float = 1e-3):
        if mode not in ("tape", "fd"):
            raise DynamicsError(f"analytic mode must be 'tape' or 'fd', got {mode!r}")
        self.mode, self.fd_eps, self.P = mode, fd_eps, num_points
        n_worlds = num_points if mode == "tape" else num_points * (1 + 2 * DQ + DU)
        self.world = w = world.replica(n_worlds, requires_grad=(mode == "tape"))
        self.substeps = w.cfg.sim.substeps
        d = w.device
        self._coords = wp.array(w.arm_coords.astype(np.int32), dtype=int, device=d)
        self._dofs = wp.array(w.arm_dofs.astype(np.int32), dtype=int, device=d)
        self._condition = None
        if mode == "tape":
            m = w.model
            self.states = [m.state(requires_grad=True) for _ in range(self.substeps + 1)]
            self.solvers = [
                newton.solvers.SolverFeatherstone(m, use_tile_gemm=w.cfg.sim.use_tile_gemm)
                for _ in range(self.substeps)
            ]
            self.control = m.control(requires_grad=True)
            self.u = wp.zeros((n_worlds, DU), dtype=float, device=d, requires_grad=True)
            self.gravity = wp.zeros(m.joint_dof_count, dtype=float, device=d, requires_grad=True)
            self.x_next = wp.zeros((n_worlds, 2 * DQ), dtype=float, device=d, requires_grad=True)
            self.kin_state = m.state(requires_grad=True)
            self.eef = wp.zeros((n_worlds, 18), dtype=float, device=d, requires_grad=True)
            self._seeds = [wp.zeros_like(self.x_next) for _ in range(2 * DQ)]
            """Per output row of the step, the backward pass's seed: 1 at that row in every world."""
            for row, seed in enumerate(self._seeds):
                wp.launch(_seed_row, dim=n_worlds, inputs=[row, seed], device=d)
            self._seed = wp.zeros_like(self.x_next)
            """The seed the captured backward pass reads: a row's seed is copied in before each replay."""
            self._backward_graph = None
            """The backward pass, captured on the second tape linearisation (sim.graph_capture). One graph
            for all rows: a graph per row held ~35 MB each (0.5 GB per linearizer, one per object's World)."""
            self._first_tape: wp.Tape | None = None
            """The first linearisation's tape, whose ``zero()`` clears every gradient buffer a backward pass
            of the step writes (a tape knows the buffers once it has run backward)."""

    # -- placing the points ------------------------------------------------------------------

    def _place(self, q: np.ndarray, qd: np.ndarray, condition: np.ndarray, state):
        w = self.world
        key = tuple(np.round(condition, 9))
        if self._condition != key:
            w.reset(np.repeat(condition[None], w.num_worlds, axis=0))
            self._condition = key
        w.place_joint_state(q, qd, state)

    # -- tape --------------------------------------------------------------------------------

    def _forward_tape(self, u: np.ndarray):
        w = self.world
        s0 = self.states[0]
        contacts = w.collide(s0)  # contact set frozen over the control step
        self.u.assign(u.astype(np.float32))
        self.control.joint_target_q.assign(w.control.joint_target_q)
        if w.cfg.sim.gravity_compensation:
            # Off the tape: Newton's inverse-dynamics kernels give wrong adjoints, so dg/dq is
            # added by the chain rule in _linearize_tape.
            w.gravity_into(s0, self.gravity)
        tape = wp.Tape()
        with tape:
            w.launch_actuation(self.u, self.gravity, self.control.joint_f)
            dt = w.dt / self.substeps
            for k in range(self.substeps):
                self.states[k].clear_forces()
                self.solvers[k].step(self.states[k], self.states[k + 1], self.control, contacts, dt)
            wp.launch(
                _gather_joint_state,
                dim=(w.num_worlds, DQ),
                inputs=[self.states[-1].joint_q, self.states[-1].joint_qd, self._coords, self._dofs],
                outputs=[self.x_next],
                device=w.device,
            )
        return tape

    def _eef_jacobian(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """eef rows [P, 18] at (q, qd) and their Jacobian [P, 18, 14] w.r.t. (q, qd)."""
        w, m = self.world, self.world.model
        s = self.kin_state
        jq = self.states[-1].joint_q.numpy()
        jqd = self.states[-1].joint_qd.numpy()
        jq[w.arm_coords] = q
        jqd[w.arm_dofs] = qd
        jq_wp = wp.array(jq, dtype=float, device=w.device, requires_grad=True)
        jqd_wp = wp.array(jqd, dtype=float, device=w.device, requires_grad=True)
        tape = wp.Tape()
        with tape:
            newton.eval_fk(m, jq_wp, jqd_wp, s)
            w.launch_eef_terms(s, self.eef)
        e = self.eef.numpy().astype(np.float64)
        J = np.zeros((w.num_worlds, 18, 2 * DQ))
        for row in range(18):
            tape.zero()
            seed = wp.zeros_like(self.eef)
            wp.launch(_seed_row, dim=w.num_worlds, inputs=[row, seed], device=w.device)
            tape.backward(grads={self.eef: seed})
            J[:, row, :DQ] = jq_wp.grad.numpy()[w.arm_coords]
            J[:, row, DQ:] = jqd_wp.grad.numpy()[w.arm_dofs]
        return e, J

    def _backward_passes(self, tape: wp.Tape):
        """``backward(row)``: the gradients of output ``row`` of ``tape``'s step (in every world) with
        respect to its inputs, the earlier rows' zeroed first.

        With ``sim.graph_capture`` the pass is captured into a Warp graph on the second linearisation
        (the first loads the kernels) and replayed after, once per row, its seed copied in first. Every
        forward pass records the same launches on the same buffers (the states, the solvers' and the
        contact set are the linearizer's own), so a replay computes this tape's gradients: the same
        numbers as ``tape.backward``, without its per-launch cost in Python (a third of a 100-step
        linearisation, measured). A tape that has not run backward from Python does not know its
        gradient buffers, so every pass clears them through the first tape.
        """
        if self._first_tape is None:
            self._first_tape = tape
        if not self.world.cfg.sim.graph_capture or tape is self._first_tape:

            def plain(row: int) -> None:
                tape.zero()
                tape.backward(grads={self.x_next: self._seeds[row]})

            return plain
        if self._backward_graph is None:
            with wp.ScopedCapture(device=self.world.device) as capture:
                self._first_tape.zero()
                tape.backward(grads={self.x_next: self._seed})  # records the launches, runs nothing
            self._backward_graph = capture.graph

        def replay(row: int) -> None:
            wp.copy(self._seed, self._seeds[row])
            wp.capture_launch(self._backward_graph)

        return replay

    def _zero_gradients(self) -> None:
        """Clear the gradients of the step's backward passes (a replayed pass clears them too, first)."""
        self._first_tape.zero()

    def _linearize_tape(self, q, qd, u, condition):
        w = self.world
        self._place(q, qd, condition, self.states[0])
        tape = self._forward_tape(u)
        y = self.x_next.numpy().astype(np.float64)  # [P, 14] next (q, qd)
        J = np.zeros((w.num_worlds, 2 * DQ, 2 * DQ + DU))
        backward = self._backward_passes(tape)
        for row in range(2 * DQ):
            backward(row)
            J[:, row, :DQ] = self.states[0].joint_q.grad.numpy()[w.arm_coords]
            J[:, row, DQ : 2 * DQ] = self.states[0].joint_qd.grad.numpy()[w.arm_dofs]
            J[:, row, 2 * DQ :] = self.u.grad.numpy()
        self._zero_gradients()
        if w.cfg.sim.gravity_compensation:
            # x' = f(x, u + g(q)): d x'/dq += (d x'/du) (dg/dq) while |u + g| is inside the effort limit.
            dg = self._gravity_jacobian(q, condition)
            tau = u + self.gravity.numpy()[w.arm_dofs]  # g(q), evaluated for the forward pass
            inside = (np.abs(tau) < w.effort_limit).astype(np.float64)  # the clip kills the torque path
            J[:, :, :DQ] += np.einsum("prj,pj,pjk->prk", J[:, :, 2 * DQ :], inside, dg)
        e, Je = self._eef_jacobian(y[:, :DQ], y[:, DQ:])
        return y, J, e, Je

    def _gravity_at(self, q: np.ndarray, condition: np.ndarray) -> np.ndarray:
        """g(q) [P, 7] of the arm at configurations q: [P, 7]."""
        w = self.world
        self._place(q, np.zeros_like(q), condition, w.state_0)
        return w.gravity_torque()

    def _gravity_jacobian(self, q: np.ndarray, condition: np.ndarray, eps: float = 1e-2) -> np.ndarray:
        """dg/dq [P, 7, 7] by central differences (g is smooth; a few cheap kinematic passes)."""
        dg = np.zeros((q.shape[0], DQ, DQ))
        for j in range(DQ):
            dq = np.zeros(DQ)
            dq[j] = eps
            dg[:, :, j] = (self._gravity_at(q + dq, condition) - self._gravity_at(q - dq, condition)) / (2 * eps)
        return dg

    # -- finite differences ------------------------------------------------------------------

    def _linearize_fd(self, q, qd, u, condition):
        w, P, eps = self.world, self.P, self.fd_eps
        n_in = 2 * DQ + DU
        z = np.concatenate([q, qd, u], axis=1)  # [P, 21]
        Z = np.repeat(z[:, None], 1 + n_in, axis=1)  # [P, 1 + 21, 21]
        Z[:, 1:] += eps * np.eye(n_in)[None]
        Z = Z.reshape(P * (1 + n_in), n_in)
        self._place(Z[:, :DQ], Z[:, DQ : 2 * DQ], condition, w.state_0)
        # Contacts detected once per control step, as on the tape (collision is ~40% of a substep).
        w.actuate(Z[:, 2 * DQ :])
        w.simulate(self.substeps, collide_every=self.substeps)
        x1 = w.state().reshape(P, 1 + n_in, DX)
        base = x1[:, 0]
        J = (x1[:, 1:] - base[:, None]).transpose(0, 2, 1) / eps  # [P, 32, 21]
        return base, J

    # -- public ------------------------------------------------------------------------------

    def linearize(self, x: np.ndarray, u: np.ndarray, condition: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Next states ``[P, dX]`` and Jacobians ``[P, dX, dX+dU]`` of the step at ``x: [P, dX], u: [P, dU]``.

        The eef columns of the Jacobian are zero: the eef terms of x are functions of (q, qdot),
        which carry their whole effect.
        """
        if x.shape != (self.P, DX) or u.shape != (self.P, DU):
            raise DynamicsError(
                f"linearize expects x [{self.P}, {DX}] and u [{self.P}, {DU}], got {x.shape}, {u.shape}"
            )
        q, qd = x[:, :DQ], x[:, DQ : 2 * DQ]
        Fm = np.zeros((self.P, DX, DX + DU))
        if self.mode == "tape":
            y, J, e, Je = self._linearize_tape(q, qd, u, condition)
            x_next = np.concatenate([y, e], axis=1)
            Fm[:, : 2 * DQ, : 2 * DQ] = J[:, :, : 2 * DQ]
            Fm[:, : 2 * DQ, DX:] = J[:, :, 2 * DQ :]
            Fm[:, 2 * DQ :, : 2 * DQ] = Je @ J[:, :, : 2 * DQ]
            Fm[:, 2 * DQ :, DX:] = Je @ J[:, :, 2 * DQ :]
        else:
            x_next, J = self._linearize_fd(q, qd, u, condition)
            Fm[:, :, : 2 * DQ] = J[:, :, : 2 * DQ]
            Fm[:, :, DX:] = J[:, :, 2 * DQ :]
        return x_next, Fm


class AnalyticDynamics(Dynamics):
    """Linearise Newton's step around the samples' mean trajectory; noise from the residuals.

    The mean trajectory is the centre of the Gaussian trajectory distribution the trajectory
    optimiser works with; linearising each sample instead would cost N times as much.
    ``dyn_covar`` is the covariance of the samples' one-step residuals under the linear model
    (shrunk towards its time average) plus ``covar_floor * I``. Stateless between fits, so one
    instance serves every condition of its World.
    """

    shared = True

    def __init__(self, world: World, horizon: int, mode: str = "tape", covar_floor: float = 1e-6, fd_eps: float = 1e-3):
        self.world, self.fd_eps = world, fd_eps
        self.linearizer = StepLinearizer(world, horizon - 1, mode=mode, fd_eps=fd_eps)
        self._fd: StepLinearizer | None = None
        self.covar_floor = covar_floor
        self.fd_steps = 0
        """How many diverged tape steps were linearised again by finite differences, over all fits."""
        self.repaired_steps = 0
        """How many diverged step Jacobians (tape and finite differences) took a neighbour's, over all fits."""

    @classmethod
    def build(cls, cfg: WorldConfig, world: World, horizon: int) -> AnalyticDynamics:
        d = cfg.dynamics
        return cls(world, horizon, mode=d.analytic_mode, covar_floor=d.covar_floor, fd_eps=d.fd_eps)

    def linearize_mean(self, samples: Samples) -> tuple[np.ndarray, np.ndarray]:
        """Fm [T, dX, dX+dU] and fv [T, dX] around the mean of ``samples`` (one condition)."""
        if samples.condition is None or samples.placement is None:
            raise DynamicsError(
                "analytic dynamics needs samples.condition and samples.placement (the object placement)"
            )
        cond = np.unique(samples.condition)
        if len(cond) != 1:
            raise DynamicsError(f"fit dynamics per condition: samples span conditions {cond.tolist()}")
        T = samples.T
        if T - 1 != self.linearizer.P:
            raise DynamicsError(f"analytic dynamics was built for T = {self.linearizer.P + 1}, samples have T = {T}")
        xbar, ubar = samples.x.mean(axis=0), samples.u.mean(axis=0)
        x_next, F = self.linearizer.linearize(xbar[:-1], ubar[:-1], samples.placement[0])
        if not np.isfinite(x_next).all():
            raise SimulationError("the simulation produced non-finite states while linearising the mean trajectory")
        diverged = diverged_steps(F)
        notes = []
        if len(diverged) and self.linearizer.mode == "tape":
            F = F.copy()
            F[diverged] = self.fd_jacobians(xbar[:-1], ubar[:-1], samples.placement[0], diverged)
            self.fd_steps += len(diverged)
            notes.append(f"the tape's Jacobian diverged at t = {diverged.tolist()}: those steps by finite differences")
        F, bad = repair_diverged_steps(F)
        if len(bad):
            self.repaired_steps += len(bad)
            notes.append(f"the finite differences diverged at t = {bad.tolist()}: those take the nearest step's")
        if notes:
            print("note: analytic dynamics: " + "; ".join(notes), file=sys.stderr)
        Fm = np.concatenate([F, F[-1:]], axis=0)
        xu = np.concatenate([xbar, ubar], axis=1)
        fv = np.zeros((T, samples.dX))
        fv[:-1] = x_next - np.einsum("tij,tj->ti", F, xu[:-1])
        fv[-1] = fv[-2]
        return Fm, fv

    def fd_jacobians(self, x: np.ndarray, u: np.ndarray, placement: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """F [K, dX, dX+dU] at ``steps`` [K] of the points x: [P, dX], u: [P, dU], by one-sided finite
        differences (``fd_eps``), FD_POINTS steps per batch of worlds."""
        if self._fd is None:
            self._fd = StepLinearizer(self.world, FD_POINTS, mode="fd", fd_eps=self.fd_eps)
        out = []
        for i in range(0, len(steps), FD_POINTS):
            chunk = steps[i : i + FD_POINTS]
            points = np.resize(chunk, FD_POINTS)  # a short last batch repeats its steps
            out.append(self._fd.linearize(x[points], u[points], placement)[1][: len(chunk)])
        return np.concatenate(out)

    def fit(self, samples: Samples) -> LinearDynamics:
        Fm, fv = self.linearize_mean(samples)
        covar = residual_covariance(Fm, fv, samples, self.covar_floor)
        return LinearDynamics(Fm, fv, covar).check()
