"""MDGPS pieces on the policy side: the precision-weighted S-step loss and the policy's linearisation.

- S-step (GPS's policy_opt): the policy's mean action pi(o_t) is regressed onto each controller's
  mean action mu_t(x_t) on the visited states, weighted by the controller's precision
  (inverse action covariance), loss = mean_{n,t} (pi - mu)^T prc (pi - mu).
- Policy linearisation (the C-step's KL reference): per time step, the policy's actions on the
  samples are fitted by a linear-Gaussian controller (u = K x + k, covariance), with a ridge prior
  pooled over all time steps so a handful of samples still gives a usable fit.
"""

from __future__ import annotations

import numpy as np
import torch

from wgps.controller import LinearGaussianController


def precision_weighted_loss(pred, target, precision):
    """mean over [N] of (pred - target)^T precision (pred - target).

    pred, target: [N, dU]; precision: [N, dU, dU] (torch tensors)."""
    diff = pred - target
    return torch.einsum("ni,nij,nj->n", diff, precision, diff).mean()


def fit_policy_linearization(
    x: np.ndarray, u_policy: np.ndarray, policy_var: np.ndarray, prior_strength: float = 1.0, reg: float = 1e-6
) -> LinearGaussianController:
    """Linear-Gaussian fit of a policy from its mean actions on sampled states.

    Args:
        x: [N, T, dX] visited states.
        u_policy: [N, T, dU] the policy's mean action at each state.
        policy_var: [dU] the policy's (diagonal) action variance.
        prior_strength: weight of the pooled (all time steps) regression, in samples.
    """
    N, T, dX = x.shape
    dU = u_policy.shape[2]
    Z_all = np.concatenate([x.reshape(-1, dX), np.ones((N * T, 1))], axis=1)
    Y_all = u_policy.reshape(-1, dU)
    G = reg * np.eye(dX + 1)
    W_pool = np.linalg.solve(Z_all.T @ Z_all + G, Z_all.T @ Y_all).T  # [dU, dX + 1]
    spread = np.concatenate([x.reshape(-1, dX).var(axis=0) + reg, [1.0]])
    P = prior_strength * np.diag(spread)
    K = np.zeros((T, dU, dX))
    k = np.zeros((T, dU))
    covar = np.zeros((T, dU, dU))
    for t in range(T):
        Z = np.concatenate([x[:, t], np.ones((N, 1))], axis=1)
        Y = u_policy[:, t]
        W = np.linalg.solve(Z.T @ Z + P + G, Z.T @ Y + P @ W_pool.T).T
        K[t], k[t] = W[:, :-1], W[:, -1]
        r = Y - Z @ W.T
        covar[t] = np.diag(policy_var) + (r.T @ r) / max(N, 1) + reg * np.eye(dU)
    return LinearGaussianController(K, k, covar)
