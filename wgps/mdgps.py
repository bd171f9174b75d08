"""MDGPS: linear-Gaussian controllers per condition guide the CNN policy (PAPER.md, GPS's AlgorithmMDGPS).

One iteration:
1. sample every condition (an object and a placement), from the policy (after the first
   iteration) or the controllers, rendering the camera at every step, then run the grasp routine;
2. fit the dynamics per condition and expand the cost;
3. fit a linear-Gaussian controller to the policy on its samples (the KL reference);
4. adapt the step size from predicted vs actual improvement of that fit (GPS's _stepadjust);
5. C-step: KL-constrained LQR towards the policy's linearisation;
6. S-step: precision-weighted regression of the policy onto the new controllers on the samples,
   with the conv layers frozen during the first ``frozen_conv_iterations``.

Each training object has its own World (its own Newton model); placements are shared, the samples
per condition are split between the objects.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np
import torch

from wgps.algorithm import CStepState, StackedController, adjusted_step_mult, condition_info, final_eef_distance
from wgps.cost import GraspCost
from wgps.dynamics import make_dynamics
from wgps.policy.networks import PolicyNet
from wgps.policy.policy import GaussianPolicy
from wgps.policy.sstep import fit_policy_linearization
from wgps.samples import Samples
from wgps.sampling import sample
from wgps.trajopt import init_controller, update
from wgps.world import DX, World


@dataclass
class MDGPSStats:
    iteration: int
    mean_cost: float
    final_eef_distance_m: float
    grasp_success: float
    sampled_from: str
    kl: float
    step_mult: float
    eta: float
    sstep_loss: float
    conv_trained: bool
    t_sample: float
    t_grasp: float
    t_dynamics: float
    t_policy_fit: float
    t_trajopt: float
    t_sstep: float
    t_total: float
    samples_used: int


@dataclass
class _ObjectGroup:
    """The conditions of one training object: their World and which global conditions they are."""

    name: str
    cfg: object
    world: World
    conditions: np.ndarray  # [M_o] global condition indices
    cond_of_world: np.ndarray  # [W] global condition index of each world


class MDGPSAlgorithm(CStepState):
    """The MDGPS outer loop over conditions = training objects x placements."""

    def __init__(self, cfg, vision_encoder_state: dict | None = None, rng: np.random.Generator | None = None, progress: bool = False):
        self.cfg = cfg
        a = cfg.algorithm
        self.progress = progress
        self.placements = np.asarray(cfg.scene.conditions, dtype=np.float64)
        objects = list(a.objects) or [cfg.scene.object]
        P = len(self.placements)
        self.N = max(2, math.ceil(a.samples_per_condition / len(objects)))
        self.T = cfg.sim.horizon
        self.M = P * len(objects)
        self.groups: list[_ObjectGroup] = []
        self.dynamics = [None] * self.M
        for o, name in enumerate(objects):
            ocfg = dataclasses.replace(cfg, scene=dataclasses.replace(cfg.scene, object=name))
            conds = o * P + np.arange(P)
            world = World(ocfg, num_worlds=P * self.N)
            self.groups.append(_ObjectGroup(name, ocfg, world, conds, np.repeat(conds, self.N)))
            if cfg.dynamics.kind == "fitted":
                for m in conds:
                    self.dynamics[m] = make_dynamics(ocfg, self.T)
            else:
                shared = make_dynamics(ocfg, self.T)
                for m in conds:
                    self.dynamics[m] = shared
        self.cost = GraspCost(cfg.cost)
        w0 = self.groups[0].world
        inertia = np.diag(w0.mass_matrix()[0])
        self.ctrls = [init_controller(self.T, DX, w0.initial_q, inertia, cfg.trajopt) for _ in range(self.M)]
        self.step_mult = np.ones(self.M)
        self.eta = np.ones(self.M)
        self.prev: list[tuple | None] = [None] * self.M  # (policy fit, TrajInfo, mean grasp cost) of the last iteration
        self.rng = rng or np.random.default_rng(cfg.seed)
        torch.manual_seed(cfg.seed)
        net = PolicyNet(cfg.camera.height)
        if vision_encoder_state is not None:
            net.encoder.load_state_dict(vision_encoder_state)
        self.policy = GaussianPolicy(net)
        self.samples_used = 0

    # -- sampling ---------------------------------------------------------------------------

    def _placement(self, m: np.ndarray) -> np.ndarray:
        return self.placements[np.asarray(m) % len(self.placements)]

    def run_samples(self, on_policy: bool, noise_scale: float = 1.0) -> tuple[Samples, float, float]:
        """Samples of every condition (images rendered), grasp outcomes included; (samples, t_sample, t_grasp)."""
        parts, t_sample, t_grasp = [], 0.0, 0.0
        for g in self.groups:
            if on_policy:
                ctrl = self.policy
            else:
                ctrl = StackedController([self.ctrls[m] for m in g.conditions], g.cond_of_world - g.conditions[0])
            ctrl.noise_scale = noise_scale
            t0 = time.perf_counter()
            s = sample(g.world, ctrl, self._placement(g.cond_of_world), g.cond_of_world, self.rng, render=True, progress=self.progress)
            t1 = time.perf_counter()
            s.grasp_success = g.world.grasp().success
            t_sample += t1 - t0
            t_grasp += time.perf_counter() - t1
            ctrl.noise_scale = 1.0
            parts.append(s)
        return Samples.concatenate(parts), t_sample, t_grasp

    # -- the S-step -------------------------------------------------------------------------

    def _sstep(self, samples: Samples, train_conv: bool) -> list[float]:
        """Train the policy on the samples' states towards the current controllers' mean actions."""
        N, T = samples.N, samples.T
        K = np.stack([self.ctrls[m].K for m in samples.condition])  # [N, T, dU, dX]
        k = np.stack([self.ctrls[m].k for m in samples.condition])
        prc = np.stack([self.ctrls[m].inv_pol_covar for m in samples.condition])  # [N, T, dU, dU]
        u_target = np.einsum("ntij,ntj->nti", K, samples.x) + k
        flat = lambda a: a.reshape(N * T, *a.shape[2:])
        return self.policy.fit(flat(samples.obs_image), flat(samples.x), flat(u_target), flat(prc), self.cfg.policy, train_conv, self.rng)

    def _policy_fits(self, samples: Samples) -> list:
        """Per condition, the linear-Gaussian fit of the policy on that condition's samples."""
        N, T = samples.N, samples.T
        flat_img = samples.obs_image.reshape(N * T, *samples.obs_image.shape[2:])
        u_pol = self.policy.mean_actions(flat_img, samples.x.reshape(N * T, -1)).reshape(N, T, -1)
        fits = []
        for m in range(self.M):
            sel = samples.condition == m
            fits.append(fit_policy_linearization(samples.x[sel], u_pol[sel], self.policy.var, self.cfg.policy.linearization_prior))
        return fits

    # -- one iteration -----------------------------------------------------------------------

    def iteration(self, itr: int) -> MDGPSStats:
        t_start = time.perf_counter()
        on_policy = self.cfg.algorithm.sample_on == "policy" and itr > 0
        samples, t_sample, t_grasp = self.run_samples(on_policy)
        self.samples_used += samples.N
        train_conv = itr >= self.cfg.algorithm.frozen_conv_iterations
        t_dyn = t_opt = t_sstep = 0.0
        infos, costs, grasps = [], [], []
        for m in range(self.M):
            S = samples.take(samples.condition == m)
            t0 = time.perf_counter()
            info, cost, grasp = condition_info(S, self.dynamics[m], self.cost, self.cfg.algorithm.initial_state_var)
            t_dyn += time.perf_counter() - t0
            infos.append(info)
            costs.append(cost)
            grasps.append(grasp)
        losses = []
        if itr == 0:  # GPS: first catch the policy up to the initial controllers
            t0 = time.perf_counter()
            losses += self._sstep(samples, train_conv)
            t_sstep += time.perf_counter() - t0
        t0 = time.perf_counter()
        fits = self._policy_fits(samples)
        t_fit = time.perf_counter() - t0
        kls = []
        t0 = time.perf_counter()
        for m in range(self.M):
            self.step_mult[m] = adjusted_step_mult(self.prev[m], fits[m], infos[m], grasps[m], self.step_mult[m], self.cfg.trajopt)
            self.prev[m] = (fits[m], infos[m], grasps[m])
            self.ctrls[m], self.eta[m], kl, _ = update(infos[m], fits[m], self.step_mult[m], self.cfg.trajopt, eta=self.eta[m])
            kls.append(kl)
        t_opt = time.perf_counter() - t0
        t0 = time.perf_counter()
        losses += self._sstep(samples, train_conv)
        t_sstep += time.perf_counter() - t0
        tail = losses[-max(1, len(losses) // 10) :]
        return MDGPSStats(
            iteration=itr,
            mean_cost=float(np.mean(np.concatenate(costs))),
            final_eef_distance_m=float(final_eef_distance(samples.x).mean()),
            grasp_success=float(samples.grasp_success.mean()),
            sampled_from="policy" if on_policy else "controllers",
            kl=float(np.mean(kls)),
            step_mult=float(self.step_mult.mean()),
            eta=float(np.exp(np.mean(np.log(self.eta)))),
            sstep_loss=float(np.mean(tail)),
            conv_trained=bool(train_conv),
            t_sample=t_sample,
            t_grasp=t_grasp,
            t_dynamics=t_dyn,
            t_policy_fit=t_fit,
            t_trajopt=t_opt,
            t_sstep=t_sstep,
            t_total=time.perf_counter() - t_start,
            samples_used=self.samples_used,
        )

    def evaluate(self, recorder_dir=None) -> dict:
        """Noise-free policy rollouts on every condition: grasp success and final eef distance per object.

        With ``recorder_dir``, each object's rollouts are recorded to ``<dir>/<object>.usda``
        (the first world shown).
        """
        from wgps.recording import Recorder, recording_path

        per_object = {}
        for g in self.groups:
            rec = None
            if recorder_dir is not None:
                rec = g.world.recorder = Recorder(g.world, recording_path(recorder_dir, g.name), visible_worlds=1)
            try:
                self.policy.noise_scale = 0.0
                s = sample(g.world, self.policy, self._placement(g.cond_of_world), g.cond_of_world, self.rng, render=True)
                success = g.world.grasp().success
            finally:
                self.policy.noise_scale = 1.0
                g.world.recorder = None
                if rec is not None:
                    rec.close()
            per_object[g.name] = {
                "grasp_success": float(success.mean()),
                "final_eef_distance_m": float(final_eef_distance(s.x).mean()),
                "rollouts": int(s.N),
            }
        return {
            "grasp_success": float(np.mean([v["grasp_success"] for v in per_object.values()])),
            "final_eef_distance_m": float(np.mean([v["final_eef_distance_m"] for v in per_object.values()])),
            "per_object": per_object,
        }

    # -- checkpointing ------------------------------------------------------------------------

    def state_dict(self) -> dict:
        return {**super().state_dict(), "policy": self.policy.state_dict()}

    def load_state_dict(self, s: dict) -> None:
        super().load_state_dict(s)
        self.policy.load_state_dict(s["policy"])
