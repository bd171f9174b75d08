"""MDGPS: linear-Gaussian controllers per condition guide the CNN policy (PAPER.md, GPS's AlgorithmMDGPS).

One iteration (the skeleton is :class:`wgps.algorithm.Algorithm`):
1. sample every condition (an object and a placement), from the policy (after the first
   iteration) or the controllers, rendering the camera at every step, then run the grasp routine;
2. fit the dynamics per condition and expand the cost;
3. fit a linear-Gaussian controller to the policy on its samples (the KL reference);
4. adapt the step size from predicted vs actual improvement of that fit (GPS's _stepadjust);
5. C-step: KL-constrained LQR towards the policy's linearisation;
6. S-step: precision-weighted regression of the policy onto the new controllers on the samples,
   with the conv layers frozen during the first ``frozen_conv_iterations``; with
   ``policy.replay_iterations`` > 1 also onto the latest iterations' samples and their targets.

Each training object has its own World (its own Newton model); see :class:`wgps.algorithm.Algorithm`
for which conditions an iteration samples and how many samples each gets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from wgps.algorithm import Algorithm, IterationStats
from wgps.controller import Controller, LinearGaussianController
from wgps.policy.policy import GaussianPolicy, mean_policy, policy_net
from wgps.policy.sstep import fit_policy_linearization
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
    points_error_cm: float = float("nan")
    t_policy_fit: float = 0.0
    t_sstep: float = 0.0


@dataclass
class SStepData:
    """One iteration's S-step regression data, flattened over its samples' time steps (B = N T)."""

    images: np.ndarray
    """[B, H, W, 3] uint8 camera images."""
    obs: np.ndarray
    """[B, dO] what the policy observed."""
    u_target: np.ndarray
    """[B, 7] the controllers' mean actions on the true states [N m]."""
    precision: np.ndarray
    """[B, 7, 7] the controllers' inverse action covariances."""
    believed: np.ndarray | None = None
    """[B, 9] the believed grasping posture's points [m] the observation was measured against."""
    targets: np.ndarray | None = None
    """[B, 9] the true grasping posture's points [m]."""
    features: torch.Tensor | None = None
    """[B, 64] the images' feature points under the encoder of ``encoder_version``; None: not computed."""
    encoder_version: int = -1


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
        self._points_error = float("nan")
        """This iteration's mean :meth:`GaussianPolicy.points_errors` [cm], by the policy before its S-steps:
        on samples it has not trained on; NaN without the head."""
        self._replay: list[SStepData] = []
        """The latest iterations' S-step data (at most policy.replay_iterations - 1), oldest first."""
        self._encoder_version = 0
        """Counts the S-steps that trained the conv layers: feature points computed before are stale."""
        self._feature_cache: tuple[np.ndarray, int, torch.Tensor] | None = None
        self._sampled_with: int | None = None
        """The encoder version the latest samples' acting policy had (None: the controllers acted)."""
        self._earlier: list[dict] = []
        """The policy's state after each of the S-steps before the latest one that the trained policy averages
        (at most policy.average_iterations - 1), oldest first; the latest is ``self.policy``."""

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
        """The policy training delivers: the mean weights of the latest S-steps' policies
        (policy.average_iterations), the latest one's variance and observation normalisation."""
        if not self._earlier:
            return self.policy
        return mean_policy([*self._earlier, self.policy.state_dict()], self.cfg.camera.height)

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

    def _sstep(self, samples: Samples, train_conv: bool, keep: bool = False) -> list[float]:
        """Train the policy on the samples' states towards the current controllers' mean actions (and on
        the replayed iterations'); ``keep``: replay this iteration's data in the next S-steps."""
        N, T = samples.N, samples.T
        ctrls = [self.states[m].controller for m in samples.condition]
        K = np.stack([c.K for c in ctrls])  # [N, T, dU, dX]
        k = np.stack([c.k for c in ctrls])
        prc = np.stack([c.inv_pol_covar for c in ctrls])  # [N, T, dU, dU]
        u_target = np.einsum("ntij,ntj->nti", K, samples.x) + k  # the controllers act on the true state
        flat = lambda a: a.reshape(N * T, *a.shape[2:])  # noqa: E731
        images = flat(samples.obs_image)
        believed = samples.per_step(samples.believed)
        # the policy on what it observes
        now = SStepData(
            images, flat(samples.observed()), flat(u_target), flat(prc), believed, samples.per_step(samples.targets)
        )
        data = [*self._replay, now]
        features = None
        if not train_conv:
            now.features, now.encoder_version = self._features(samples), self._encoder_version
            for d in data:
                if d.features is None or d.encoder_version != self._encoder_version:
                    d.features, d.encoder_version = self.policy.features(d.images), self._encoder_version
            features = torch.cat([d.features for d in data])

        def joined(name: str) -> np.ndarray | None:  # None where some iteration's data lacks it
            parts = [getattr(d, name) for d in data]
            return None if any(p is None for p in parts) else np.concatenate(parts)

        before = self.policy.state_dict()
        losses = self.policy.fit(
            joined("images") if train_conv and len(data) > 1 else images,
            joined("obs"),
            joined("u_target"),
            joined("precision"),
            self.cfg.policy,
            train_conv,
            self.rng,
            features=features,
            current_precision=now.precision,
            believed=joined("believed"),
            targets=joined("targets"),
        )
        if diverged(losses, self.cfg.policy.divergence_ratio):
            self.policy.load_state_dict(before)  # the conv layers too: the cached feature points stay right
            self._reverted += 1
        elif train_conv:
            self._encoder_version += 1
        if keep:
            self._replay = data[max(0, len(data) - self.cfg.policy.replay_iterations + 1) :]
        return losses

    def _train_conv(self, itr: int) -> bool:
        return itr >= self.cfg.algorithm.frozen_conv_iterations

    def kl_references(self, itr: int, samples: Samples) -> dict[int, LinearGaussianController]:
        """Per condition of the iteration, the linear-Gaussian fit of the policy on that condition's samples."""
        self._losses, self._reverted = [], 0
        errors = self.policy.points_errors(samples)  # before the S-step trains on these samples
        self._points_error = float("nan") if errors is None else float(errors.mean())
        if itr == 0:  # GPS: first catch the policy up to the initial controllers
            with self.timed("t_sstep"):
                self._losses += self._sstep(samples, self._train_conv(itr))
        with self.timed("t_policy_fit"):
            N, T = samples.N, samples.T
            flat_img = samples.obs_image.reshape(N * T, *samples.obs_image.shape[2:])
            # The policy acts on what it observes; its linear fit is in the true state the C-step uses.
            u_pol = self.policy.mean_actions(
                flat_img,
                samples.observed().reshape(N * T, -1),
                self._features(samples),
                samples.per_step(samples.believed),
            ).reshape(N, T, -1)
            fits = {}
            for m in self.active:
                sel = samples.condition == m
                fits[m] = fit_policy_linearization(
                    samples.x[sel], u_pol[sel], self.policy.var, self.cfg.policy.linearization_prior
                )
        return fits

    def after_cstep(self, itr: int, samples: Samples) -> dict:
        train_conv = self._train_conv(itr)
        averaged = self.cfg.policy.average_iterations - 1  # earlier S-steps' policies in the average
        if itr > 0 and averaged:  # the policy after the last iteration's S-step (iteration 0 has none before it)
            self._earlier = [*self._earlier, self.policy.state_dict()][-averaged:]
        with self.timed("t_sstep"):
            self._losses += self._sstep(samples, train_conv, keep=True)
        tail = self._losses[-max(1, len(self._losses) // 10) :]
        return {
            "sampled_from": "policy" if self._on_policy(itr) else "controllers",
            "sstep_loss": float(np.mean(tail)),
            "conv_trained": bool(train_conv),
            "sstep_reverted": self._reverted,
            "points_error_cm": self._points_error,
        }

    # -- checkpointing ------------------------------------------------------------------------

    def state_dict(self) -> dict:
        replay = [
            {k: getattr(d, k) for k in ("images", "obs", "u_target", "precision", "believed", "targets")}
            for d in self._replay
        ]
        return {**super().state_dict(), "policy": self.policy.state_dict(), "replay": replay, "earlier": self._earlier}

    def load_state_dict(self, s: dict) -> None:
        super().load_state_dict(s)
        self.policy.load_state_dict(s["policy"])
        # Feature points are recomputed from the images: the same encoder on the same batches gives the same.
        self._replay = [SStepData(**d) for d in s.get("replay", [])]  # checkpoints before replay lack it
        self._earlier = s.get("earlier", [])  # checkpoints before the average lack it
