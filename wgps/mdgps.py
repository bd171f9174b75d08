"""MDGPS: linear-Gaussian controllers per condition guide the CNN policy (GPS's AlgorithmMDGPS, as in the paper).

One iteration (the skeleton is :class:`wgps.algorithm.Algorithm`):
1. sample every condition (an object and a placement), from the policy (after the first
   iteration) or the controllers, rendering the camera at every step, then run the grasp routine;
2. fit the dynamics per condition and expand the cost;
3. fit a linear-Gaussian controller to the policy on its samples (the KL reference);
4. adapt the step size from predicted vs actual improvement of that fit (GPS's _stepadjust);
5. C-step: KL-constrained LQR towards the policy's linearisation;
6. S-step: precision-weighted regression of the policy onto the new controllers on the samples,
   with the conv layers frozen during the first ``frozen_conv_iterations``.

Each training object has its own World (its own Newton model); see :class:`wgps.algorithm.Algorithm`
for which conditions an iteration samples and how many samples each gets.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from wgps.algorithm import Algorithm, IterationStats
from wgps.controller import Controller, LinearGaussianController
from wgps.policy.policy import GaussianPolicy, policy_net
from wgps.policy.sstep import fit_policy_linearization
from wgps.refine import Refiner
from wgps.rollout import final_eef_distance
from wgps.samples import Samples


def diverged(losses: list[float], ratio: float) -> bool:
    """Whether an S-step's Adam losses ended (the mean of their last tenth) above ``ratio`` times where they
    started (the first step's, at the weights before it), or not finite; never for ``ratio`` 0."""
    if ratio <= 0 or not losses:
        return False
    last = float(np.mean(losses[-max(1, len(losses) // 10) :]))
    return not (np.isfinite(last) and last <= ratio * losses[0])


@dataclass
class MDGPSStats(IterationStats):
    sampled_from: str = ""
    sstep_loss: float = float("nan")
    conv_trained: bool = False
    sstep_reverted: int = 0
    t_policy_fit: float = 0.0
    t_sstep: float = 0.0
    distill_before_nm: float = float("nan")
    """RMS difference [N m] of the policy's mean torques from the new controllers' on the iteration's samples
    before its S-step: what the S-step has to close, on samples it was never fitted to."""
    distill_after_nm: float = float("nan")
    """The same after the S-step (on the samples it was fitted to)."""


@dataclass
class RefineStats:
    """One refinement iteration's figures (a row of metrics.csv; :mod:`wgps.refine`)."""

    iteration: int
    mean_cost: float
    """The samples' mean cost (the study's, with the grasp term)."""
    final_eef_distance_m: float
    grasp_success: float
    grasp_offset_cm: float
    refine_loss: float
    """The samples' mean refinement loss L (the cost over the last ``final_steps`` and the action penalty)."""
    grad_norm: float
    """Norm of the samples' mean gradient before clipping."""
    grad_clipped: int
    """Samples whose gradient was clipped (norm above ``refine.clip``)."""
    grad_spread_first: float
    """The first window's gradient spread over samples (:func:`wgps.refine.gradient_spread`)."""
    grad_spread_last: float
    """The last window's (the approach's end, where the fingers meet the object)."""
    cut_steps: int
    """Steps whose tape Jacobian diverged (the gradient cut there)."""
    t_sample: float
    t_grasp: float
    t_dynamics: float
    """The workers' linearisation and gradient time [s]."""
    t_workers: float
    t_sstep: float
    """The learner's Adam step [s]."""
    t_total: float
    samples_used: int


class MDGPSAlgorithm(Algorithm):
    """The MDGPS outer loop over conditions = training objects x placements."""

    Stats = MDGPSStats
    needs_images = True

    def __init__(
        self,
        cfg,
        vision=None,
        rng: np.random.Generator | None = None,
        progress: bool = False,
        pool=None,
    ):
        super().__init__(cfg, rng=rng, progress=progress, pool=pool)
        torch.manual_seed(cfg.seed)
        net = policy_net(cfg)
        if vision is not None:
            net.load_vision(vision)
        self.policy = GaussianPolicy(net)
        self._losses: list[float] = []
        self._reverted = 0
        """This iteration's S-steps undone for diverging (policy.divergence_ratio)."""
        self._encoder_version = 0
        """Counts the S-steps that trained the conv layers: feature points computed before are stale."""
        self._feature_cache: tuple[np.ndarray, int, torch.Tensor] | None = None
        self._sampled_with: int | None = None
        """The encoder version the latest samples' acting policy had (None: the controllers acted)."""
        self.refiner: Refiner | None = None
        """The refinement's learner (:mod:`wgps.refine`), from the first refinement iteration on."""

    def _on_policy(self, itr: int | None) -> bool:
        return itr is None or (self.cfg.algorithm.sample_on == "policy" and itr > 0)

    def acting_controller(self, name: str, itr: int | None) -> Controller:
        if itr is None:
            return self.trained_policy()
        if self._on_policy(itr):
            self._sampled_with = self._encoder_version
            return self.policy
        self._sampled_with = None
        return super().acting_controller(name, itr)

    def trained_policy(self) -> GaussianPolicy:
        """The policy training delivers (``policy.pt``, the final evaluation): the latest S-step's."""
        return self.policy

    # -- the S-step -------------------------------------------------------------------------

    def _features(self, samples: Samples) -> torch.Tensor:
        """Feature points [N T, 64] of this iteration's images, computed once per encoder: the KL
        reference's fit and a frozen-conv S-step use the same ones. Samples the policy drew with the
        current encoder bring the ones it acted on (the same numbers: the conv layers' output does not
        depend on the batch they run in)."""
        c = self._feature_cache
        if c is None or c[0] is not samples.obs_image or c[1] != self._encoder_version:
            B = samples.N * samples.T
            if samples.obs_features is not None and self._sampled_with == self._encoder_version:
                features = torch.from_numpy(samples.obs_features.reshape(B, -1))
            else:
                features = self.policy.features(samples.obs_image.reshape(B, *samples.obs_image.shape[2:]))
            c = self._feature_cache = (samples.obs_image, self._encoder_version, features)
        return c[2]

    def _sstep(self, samples: Samples, train_conv: bool) -> list[float]:
        """Train the policy on the samples' states towards the current controllers' mean actions."""
        N, T = samples.N, samples.T
        prc = np.stack([self.states[m].controller.inv_pol_covar for m in samples.condition])  # [N, T, dU, dU]
        u_target = self._controller_actions(samples)  # the controllers act on the true state
        flat = lambda a: a.reshape(N * T, *a.shape[2:])  # noqa: E731
        before = self.policy.state_dict()
        losses = self.policy.fit(
            flat(samples.obs_image),
            flat(samples.observed()),  # the policy on what it observes
            flat(u_target),
            flat(prc),
            self.cfg.policy,
            train_conv,
            self.rng,
            features=None if train_conv else self._features(samples),
        )
        if diverged(losses, self.cfg.policy.divergence_ratio):
            self.policy.load_state_dict(before)  # the conv layers too: the cached feature points stay right
            self._reverted += 1
        elif train_conv:
            self._encoder_version += 1
        return losses

    def _train_conv(self, itr: int) -> bool:
        return itr >= self.cfg.algorithm.frozen_conv_iterations

    def kl_references(self, itr: int, samples: Samples) -> dict[int, LinearGaussianController]:
        """Per condition of the iteration, the linear-Gaussian fit of the policy on that condition's samples."""
        self._losses, self._reverted = [], 0
        if itr == 0:  # GPS: first catch the policy up to the initial controllers
            with self.timed("t_sstep"):
                self._losses += self._sstep(samples, self._train_conv(itr))
        with self.timed("t_policy_fit"):
            N, T = samples.N, samples.T
            flat_img = samples.obs_image.reshape(N * T, *samples.obs_image.shape[2:])
            # The policy acts on what it observes; its linear fit is in the true state the C-step uses.
            u_pol = self.policy.mean_actions(
                flat_img, samples.observed().reshape(N * T, -1), self._features(samples)
            ).reshape(N, T, -1)
            fits = {}
            for m in self.active:
                sel = samples.condition == m
                fits[m] = fit_policy_linearization(
                    samples.x[sel], u_pol[sel], self.policy.var, self.cfg.policy.linearization_prior
                )
        return fits

    def _controller_actions(self, samples: Samples) -> np.ndarray:
        """[N, T, dU] the current controllers' mean actions on the samples' true states."""
        ctrls = [self.states[m].controller for m in samples.condition]
        K = np.stack([c.K for c in ctrls])  # [N, T, dU, dX]
        k = np.stack([c.k for c in ctrls])
        return np.einsum("ntij,ntj->nti", K, samples.x) + k

    def _distillation_rms(self, samples: Samples) -> float:
        """RMS [N m] of the policy's mean torques (on what it observes) minus the controllers' on the samples."""
        N, T = samples.N, samples.T
        u_pol = self.policy.mean_actions(
            samples.obs_image.reshape(N * T, *samples.obs_image.shape[2:]),
            samples.observed().reshape(N * T, -1),
            self._features(samples),
        )
        return float(np.sqrt(np.mean((u_pol - self._controller_actions(samples).reshape(N * T, -1)) ** 2)))

    def after_cstep(self, itr: int, samples: Samples) -> dict:
        train_conv = self._train_conv(itr)
        before = self._distillation_rms(samples)
        with self.timed("t_sstep"):
            self._losses += self._sstep(samples, train_conv)
        tail = self._losses[-max(1, len(self._losses) // 10) :]
        return {
            "distill_before_nm": before,
            "distill_after_nm": self._distillation_rms(samples),
            "sampled_from": "policy" if self._on_policy(itr) else "controllers",
            "sstep_loss": float(np.mean(tail)),
            "conv_trained": bool(train_conv),
            "sstep_reverted": self._reverted,
        }

    # -- refinement through the differentiable episode ---------------------------------------

    def refine_iteration(self, itr: int) -> RefineStats:
        """Sample every condition with the policy, and step its head along the workers' refinement gradients."""
        t_start = time.perf_counter()
        self._timings = {k: 0.0 for k in ("t_sample", "t_grasp", "t_dynamics", "t_workers", "t_sstep")}
        if self.refiner is None:
            self.refiner = Refiner(self.policy.net, self.cfg.refine)
        self.draw_conditions()
        results = self.run_jobs(itr, refine=self.refiner.refinement())
        samples = Samples.concatenate([r.trials.samples for r in results.values()])
        self.samples_used += samples.N
        with self.timed("t_sstep"):
            figures = self.refiner.step([r.gradients for r in results.values()])
        cost = self.cost.eval(samples.x, samples.u).l.sum(axis=1) + self.cost.grasp_term(samples.grasp_success)
        reach = np.concatenate([r.trials.outcome.reach_xy for r in results.values()])
        return RefineStats(
            iteration=itr,
            mean_cost=float(cost.mean()),
            final_eef_distance_m=float(final_eef_distance(samples.x).mean()),
            grasp_success=float(samples.grasp_success.mean()),
            grasp_offset_cm=float(100 * reach.mean()),
            **figures,
            **self._timings,
            t_total=time.perf_counter() - t_start,
            samples_used=self.samples_used,
        )

    # -- checkpointing ------------------------------------------------------------------------

    def state_dict(self) -> dict:
        s = {**super().state_dict(), "policy": self.policy.state_dict()}
        if self.refiner is not None:
            s["refiner"] = self.refiner.state_dict()
        return s

    def load_state_dict(self, s: dict) -> None:
        super().load_state_dict(s)
        self.policy.load_state_dict(s["policy"])
        if "refiner" in s:
            self.refiner = Refiner(self.policy.net, self.cfg.refine)
            self.refiner.load_state_dict(s["refiner"])
        # A checkpoint from before 2026-12-24 may hold "replay" and "earlier" (policy.replay_iterations and
        # policy.average_iterations, retired): empty at their defaults, and ignored.
