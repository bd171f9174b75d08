"""Refinement of the policy through Newton's differentiable episode: the gradient of the study's cost along
the policy's own samples, into its fully connected layers (``[refine]``, after MDGPS's iterations).

One sample is x_t, u_t, the feature points f_t the policy acted on and what it observed o_t (t < T), with

    u_t = pi(f_t, o_t) + e_t        (e_t: the sample's action noise, held fixed)
    x_{t+1} = step(x_t, u_t)        (Newton's episode; o_t - x_t is constant, a believed grasp posture)

and its loss

    L = 1/T sum_t [ 1[t >= T - final_steps] l(x_t, u_t) + trust |pi(f_t, o_t) - pi_ref(f_t, o_t)|^2 ]

with l the study's cost per step (:class:`wgps.cost.GraspCost`, without the grasp term) and pi_ref the policy
as MDGPS left it (the trust region). Its gradient runs backwards through the episode: a torch graph whose
steps are the step's Jacobians from Newton's tape at the sample's own (x_t, u_t)
(:class:`~wgps.dynamics.analytic.StepLinearizer`),

    x~_{t+1} = x_{t+1} + Fx_t (x~_t - x_t) + Fu_t (u~_t - u_t),

which has the sample's values and the episode's first derivatives; the cost enters by its gradient
(``lx . x~ + lu . u~``), so the graph's gradient is dL/dtheta. The graph is cut every ``window`` steps
(truncated backpropagation: a window's first state is taken as given) and after a step whose Jacobian
diverged (:func:`~wgps.dynamics.analytic.diverged_steps`). The image features are detached.

A worker returns each window's gradient per sample (:class:`Gradients`); the learner clips each sample's to a norm,
averages them and takes an Adam step (:class:`Refiner`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from wgps.config import RefineConfig
from wgps.cost import GraspCost
from wgps.dynamics.analytic import StepLinearizer, diverged_steps
from wgps.policy.networks import PolicyNet
from wgps.samples import Samples
from wgps.world import DX


@dataclass
class Refinement:
    """What a worker needs to return a job's refinement gradients (a :class:`~wgps.workers.Job`'s ``refine``)."""

    reference: dict
    """The state dict of the policy's net as MDGPS left it (pi_ref)."""
    window: int
    trust: float
    final_steps: int


@dataclass
class Gradients:
    """One job's refinement gradients."""

    per_window: np.ndarray
    """[N, K, P] the gradient of each sample's loss from each of its K windows, P the head's parameters."""
    loss: np.ndarray
    """[N] each sample's loss L."""
    cut_steps: int
    """Steps whose Jacobian diverged (the graph cut after them)."""


def step_jacobians(linearizer: StepLinearizer, samples: Samples) -> np.ndarray:
    """F [N, T-1, dX, dX+dU]: the step's Jacobians at each sample's own (x_t, u_t), t < T - 1."""
    return np.stack(
        [linearizer.linearize(samples.x[i, :-1], samples.u[i, :-1], samples.placement[i])[1] for i in range(samples.N)]
    )


def _final_mask(T: int, refinement: Refinement) -> np.ndarray:
    """[T] 1.0 at the steps whose cost is in the loss (the last ``final_steps``), else 0.0."""
    return (np.arange(T) >= T - refinement.final_steps).astype(np.float64)


def _losses(net: PolicyNet, reference: PolicyNet, samples: Samples, l: np.ndarray, refinement: Refinement):
    """[N] each sample's loss L from its cost per step ``l [N, T]``."""
    N, T = samples.N, samples.T
    with torch.no_grad():
        f = torch.as_tensor(samples.obs_features.reshape(N * T, -1), dtype=torch.float32)
        o = torch.as_tensor(samples.observed().reshape(N * T, -1), dtype=torch.float32)
        gap = (net.forward_features(f, o) - reference.forward_features(f, o)).double().numpy().reshape(N, T, -1)
    return ((l * _final_mask(T, refinement)).sum(axis=1) + refinement.trust * (gap**2).sum(axis=(1, 2))) / T


def sample_losses(
    net: PolicyNet, reference: PolicyNet, samples: Samples, cost: GraspCost, refinement: Refinement
) -> np.ndarray:
    """[N] each sample's loss L (module docstring)."""
    return _losses(net, reference, samples, cost.eval(samples.x, samples.u).l, refinement)


def policy_gradients(
    net: PolicyNet, reference: PolicyNet, samples: Samples, F: np.ndarray, cost: GraspCost, refinement: Refinement
) -> Gradients:
    """The gradient of each sample's loss L (module docstring) with respect to ``net``'s head parameters,
    per window, from the samples' states, actions and feature points (``obs_features``) and the step's
    Jacobians ``F [N, T-1, dX, dX+dU]``."""
    N, T = samples.N, samples.T
    W, mask = refinement.window, _final_mask(T, refinement)
    ex = cost.eval(samples.x, samples.u)
    lx = torch.as_tensor(ex.lx * mask[None, :, None] / T)  # [N, T, dX]
    lu = torch.as_tensor(ex.lu * mask[None, :, None] / T)
    x = torch.as_tensor(samples.x)
    u = torch.as_tensor(samples.u)
    offset = torch.as_tensor(samples.observed() - samples.x)  # the believed posture's, constant in time
    feats = torch.as_tensor(samples.obs_features, dtype=torch.float32)
    Fx, Fu = torch.as_tensor(F[..., :DX]), torch.as_tensor(F[..., DX:])
    cut = np.zeros((N, T), dtype=bool)  # after step t the graph starts again from the sample's state
    cut[:, W - 1 :: W] = True
    bad = [diverged_steps(F[i]) for i in range(N)]
    for i, steps in enumerate(bad):
        cut[i, steps] = True
    params = net.head_parameters()
    K = -(-T // W)
    per_window = np.zeros((N, K, sum(p.numel() for p in params)))
    for i in range(N):
        for k in range(K):
            surrogate = torch.zeros((), dtype=torch.float64)
            x_t = x[i, k * W]
            for t in range(k * W, min((k + 1) * W, T)):
                o_t = (x_t + offset[i, t]).float()[None]
                u_mean = net.forward_features(feats[i, t][None], o_t)[0].double()
                u_ref = reference.forward_features(feats[i, t][None], o_t)[0].double()
                u_t = u[i, t] + u_mean - u_mean.detach()  # the noise held fixed
                gap = u_mean - u_ref
                surrogate = surrogate + lx[i, t] @ x_t + lu[i, t] @ u_t + refinement.trust / T * (gap @ gap)
                if t < T - 1 and not cut[i, t]:
                    x_t = x[i, t + 1] + Fx[i, t] @ (x_t - x[i, t]) + Fu[i, t] @ (u_t - u[i, t])
                elif t < T - 1:
                    x_t = x[i, t + 1]
            grads = torch.autograd.grad(surrogate, params, allow_unused=True)
            per_window[i, k] = torch.cat(
                [(g if g is not None else torch.zeros_like(p)).reshape(-1) for g, p in zip(grads, params)]
            ).double()
    loss = _losses(net, reference, samples, ex.l, refinement)  # the expansion above, not a second one
    return Gradients(per_window, loss, int(sum(len(b) for b in bad)))


def gradient_spread(per_window: np.ndarray) -> np.ndarray:
    """[K] per window, the samples' gradients' mean squared deviation from their mean over the mean's
    squared norm (1: as much noise as signal; the spread of a gradient estimate from one sample)."""
    mean = per_window.mean(axis=0)  # [K, P]
    dev = ((per_window - mean) ** 2).sum(axis=2).mean(axis=0)
    return dev / np.maximum((mean**2).sum(axis=1), 1e-300)


def flat_parameters(net: PolicyNet) -> torch.Tensor:
    """The head's parameters as one vector [P] (the order of :func:`policy_gradients`)."""
    return torch.cat([p.detach().reshape(-1) for p in net.head_parameters()])


class Refiner:
    """The learner's side: clips the workers' per-sample gradients, averages them and steps Adam on the head."""

    def __init__(self, net: PolicyNet, cfg: RefineConfig):
        self.net, self.cfg = net, cfg
        self.reference = {k: v.clone() for k, v in net.state_dict().items()}
        self.opt = torch.optim.Adam(net.head_parameters(), lr=cfg.lr)

    def refinement(self) -> Refinement:
        c = self.cfg
        return Refinement(self.reference, c.window, c.trust, c.final_steps)

    def step(self, gradients: list[Gradients]) -> dict:
        """One Adam step on the mean of the samples' gradients, each clipped to norm ``clip``; the iteration's
        figures."""
        per_window = np.concatenate([g.per_window for g in gradients])
        per_sample = per_window.sum(axis=1)  # [N, P]
        norms = np.linalg.norm(per_sample, axis=1)
        # Per sample: one episode whose contact Jacobians blow up (a norm of 1.5e5 among norms of 1-10,
        # measured) would otherwise set the whole step's direction.
        grad = (per_sample * np.minimum(1.0, self.cfg.clip / np.maximum(norms, 1e-300))[:, None]).mean(axis=0)
        norm = float(np.linalg.norm(per_sample.mean(axis=0)))
        g = torch.as_tensor(grad, dtype=torch.float32)
        i = 0
        for p in self.net.head_parameters():
            p.grad = g[i : i + p.numel()].reshape(p.shape).clone()
            i += p.numel()
        self.opt.step()
        self.opt.zero_grad()
        spread = gradient_spread(per_window)
        return {
            "refine_loss": float(np.mean(np.concatenate([g.loss for g in gradients]))),
            "grad_norm": norm,
            "grad_clipped": int((norms > self.cfg.clip).sum()),
            "grad_spread_first": float(spread[0]),
            "grad_spread_last": float(spread[-1]),
            "cut_steps": int(sum(g.cut_steps for g in gradients)),
        }

    def state_dict(self) -> dict:
        return {"reference": self.reference, "opt": self.opt.state_dict()}

    def load_state_dict(self, s: dict) -> None:
        self.reference = s["reference"]
        self.opt.load_state_dict(s["opt"])
