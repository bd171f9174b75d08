"""The trajectory-only algorithm: per condition, sample -> fit dynamics -> KL-constrained LQR.

All conditions' samples are drawn together, one world per sample, in one Newton model; each
sample then runs the grasp routine, whose outcome enters the sample cost at the last step.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from wgps.controller import LinearGaussianController
from wgps.cost import EEF, GraspCost
from wgps.dynamics import make_dynamics
from wgps.samples import Samples
from wgps.sampling import sample
from wgps.trajopt import TrajInfo, estimate_cost, init_controller, new_step_multiplier, update
from wgps.world import DX, World


class StackedController:
    """One linear-Gaussian controller per condition, applied to the worlds of that condition."""

    def __init__(self, ctrls: list[LinearGaussianController], condition_of_world: np.ndarray):
        self.K = np.stack([c.K for c in ctrls])[condition_of_world]  # [W, T, dU, dX]
        self.k = np.stack([c.k for c in ctrls])[condition_of_world]
        self.chol = np.stack([c.chol_pol_covar for c in ctrls])[condition_of_world]
        self.T = ctrls[0].T
        self.noise_scale = 1.0

    def act(self, x: np.ndarray, t: int, noise: np.ndarray | None = None) -> np.ndarray:
        u = np.einsum("wij,wj->wi", self.K[:, t], x) + self.k[:, t]
        if noise is not None and self.noise_scale:
            u = u + self.noise_scale * np.einsum("wij,wj->wi", self.chol[:, t], noise)
        return u


@dataclass
class IterationStats:
    iteration: int
    mean_cost: float
    final_eef_distance_m: float
    grasp_success: float
    kl: float
    step_mult: float
    eta: float
    t_sample: float
    t_grasp: float
    t_dynamics: float
    t_trajopt: float
    t_total: float
    samples_used: int


def final_eef_distance(x: np.ndarray) -> np.ndarray:
    """[N] mean distance of the 3 gripper points from their targets at the last step [m]."""
    e = x[:, -1, EEF].reshape(-1, 3, 3)
    return np.linalg.norm(e, axis=-1).mean(axis=-1)


def condition_info(S: Samples, dynamics, cost: GraspCost, initial_state_var: float) -> tuple[TrajInfo, np.ndarray, float]:
    """What the C-step needs from one condition's samples: (TrajInfo, cost per sample [N], mean grasp cost)."""
    Cm, cv, cc, l = cost.quadratic(S.x, S.u)
    grasp = cost.grasp_term(S.grasp_success)
    dyn = dynamics.fit(S)
    x0 = S.x[:, 0]
    x0sigma = np.cov(x0.T, bias=True) + initial_state_var * np.eye(DX)
    return TrajInfo(dyn, Cm, cv, cc, x0.mean(axis=0), x0sigma), l.sum(axis=1) + grasp, float(grasp.mean())


def adjusted_step_mult(prev: tuple | None, ref: LinearGaussianController, info: TrajInfo, grasp: float, step_mult: float, cfg) -> float:
    """GPS's step adjustment from the last iteration's ``prev = (reference, TrajInfo, mean grasp cost)``.

    ``ref`` is this iteration's KL reference (the controller itself, or under MDGPS the policy's
    linear fit): its cost under the old and the new dynamics gives the predicted and the actual
    improvement over the old reference.
    """
    if prev is None:
        return step_mult
    prev_ref, prev_info, prev_grasp = prev
    previous = estimate_cost(prev_ref, prev_info) + prev_grasp
    predicted = estimate_cost(ref, prev_info) + prev_grasp
    actual = estimate_cost(ref, info) + grasp
    return new_step_multiplier(previous, predicted, actual, step_mult, cfg)


class CStepState:
    """Checkpointing of what every algorithm here keeps per condition: controllers, step sizes, dual
    variables, the last iteration's references, the RNG and the fitted dynamics' sample buffers."""

    def state_dict(self) -> dict:
        return {
            "K": np.stack([c.K for c in self.ctrls]),
            "k": np.stack([c.k for c in self.ctrls]),
            "pol_covar": np.stack([c.pol_covar for c in self.ctrls]),
            "step_mult": self.step_mult.copy(),
            "eta": self.eta.copy(),
            "samples_used": self.samples_used,
            "rng": self.rng.bit_generator.state,
            "prev": self.prev,
            # Fitted dynamics keep a sample buffer and a mixture seed: part of the state to resume exactly.
            "dynamics": [
                (d.buffer, d.gmm.rng.bit_generator.state) if hasattr(d, "buffer") else None for d in self.dynamics
            ],
        }

    def load_state_dict(self, s: dict) -> None:
        self.ctrls = [LinearGaussianController(s["K"][m], s["k"][m], s["pol_covar"][m]) for m in range(self.M)]
        self.step_mult = s["step_mult"].copy()
        self.eta = s["eta"].copy()
        self.samples_used = s["samples_used"]
        self.rng.bit_generator.state = s["rng"]
        self.prev = s["prev"]
        for d, saved in zip(self.dynamics, s.get("dynamics", [None] * self.M)):
            if saved is not None:
                d.buffer, d.gmm.rng.bit_generator.state = list(saved[0]), saved[1]


class TrajOptAlgorithm(CStepState):
    """Linear-Gaussian controllers per condition improved by the C-step alone."""

    def __init__(self, cfg, rng: np.random.Generator | None = None):
        self.cfg = cfg
        a = cfg.algorithm
        self.conditions = np.asarray(cfg.scene.conditions, dtype=np.float64)
        self.M, self.N, self.T = len(self.conditions), a.samples_per_condition, cfg.sim.horizon
        self.cond_of_world = np.repeat(np.arange(self.M), self.N)
        self.world = World(cfg, num_worlds=self.M * self.N)
        self.world.reset(self.conditions[self.cond_of_world])
        self.cost = GraspCost(cfg.cost)
        if cfg.dynamics.kind == "fitted":
            self.dynamics = [make_dynamics(cfg, self.T) for _ in range(self.M)]  # a sample buffer each
        else:
            shared = make_dynamics(cfg, self.T)  # stateless: one linearizer serves every condition
            self.dynamics = [shared] * self.M
        inertia = np.diag(self.world.mass_matrix()[0])
        self.ctrls = [init_controller(self.T, DX, self.world.initial_q, inertia, cfg.trajopt) for _ in range(self.M)]
        self.step_mult = np.ones(self.M)
        self.eta = np.ones(self.M)
        self.prev: list[tuple[LinearGaussianController, TrajInfo, float] | None] = [None] * self.M
        self.rng = rng or np.random.default_rng(cfg.seed)
        self.samples_used = 0

    def run_samples(self, noise_scale: float = 1.0) -> tuple[Samples, np.ndarray, float, float]:
        ctrl = StackedController(self.ctrls, self.cond_of_world)
        ctrl.noise_scale = noise_scale
        t0 = time.perf_counter()
        s = sample(self.world, ctrl, self.conditions[self.cond_of_world], self.cond_of_world, self.rng)
        t1 = time.perf_counter()
        s.grasp_success = self.world.grasp().success
        return s, s.grasp_success, t1 - t0, time.perf_counter() - t1

    def iteration(self, itr: int) -> IterationStats:
        t_start = time.perf_counter()
        samples, success, t_sample, t_grasp = self.run_samples()
        self.samples_used += samples.N
        t_dyn = t_opt = 0.0
        kls, costs = [], []
        for m in range(self.M):
            S = samples.take(self.cond_of_world == m)
            t0 = time.perf_counter()
            info, cost, grasp = condition_info(S, self.dynamics[m], self.cost, self.cfg.algorithm.initial_state_var)
            t_dyn += time.perf_counter() - t0
            costs.append(cost)
            t0 = time.perf_counter()
            self.step_mult[m] = adjusted_step_mult(self.prev[m], self.ctrls[m], info, grasp, self.step_mult[m], self.cfg.trajopt)
            self.prev[m] = (self.ctrls[m], info, grasp)
            new, self.eta[m], kl, _ = update(info, self.ctrls[m], self.step_mult[m], self.cfg.trajopt, eta=self.eta[m])
            self.ctrls[m] = new
            kls.append(kl)
            t_opt += time.perf_counter() - t0
        return IterationStats(
            iteration=itr,
            mean_cost=float(np.mean(np.concatenate(costs))),
            final_eef_distance_m=float(final_eef_distance(samples.x).mean()),
            grasp_success=float(success.mean()),
            kl=float(np.mean(kls)),
            step_mult=float(self.step_mult.mean()),
            eta=float(np.exp(np.mean(np.log(self.eta)))),
            t_sample=t_sample,
            t_grasp=t_grasp,
            t_dynamics=t_dyn,
            t_trajopt=t_opt,
            t_total=time.perf_counter() - t_start,
            samples_used=self.samples_used,
        )

    def evaluate(self, noise_scale: float = 1.0) -> dict:
        """Rollouts of the current controllers: final eef distance and grasp success."""
        samples, success, _, _ = self.run_samples(noise_scale)
        d = final_eef_distance(samples.x)
        return {"final_eef_distance_m": float(d.mean()), "grasp_success": float(success.mean()), "rollouts": int(samples.N)}
