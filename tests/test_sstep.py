from __future__ import annotations

import numpy as np
import torch

from wgps.policy.sstep import fit_policy_linearization, precision_weighted_loss


def test_precision_weighted_loss_equals_its_formula():
    g = torch.Generator().manual_seed(0)
    pred, target = torch.randn(5, 7, generator=g), torch.randn(5, 7, generator=g)
    A = torch.randn(5, 7, 7, generator=g)
    prc = A @ A.transpose(1, 2) + torch.eye(7)
    expect = sum(float((pred[n] - target[n]) @ prc[n] @ (pred[n] - target[n])) for n in range(5)) / 5
    assert abs(float(precision_weighted_loss(pred, target, prc)) - expect) < 1e-4 * expect


def test_policy_linearization_recovers_a_linear_policy():
    rng = np.random.default_rng(0)
    N, T, dX, dU = 12, 6, 5, 3
    K = rng.normal(size=(T, dU, dX))
    k = rng.normal(size=(T, dU))
    x = rng.normal(size=(N, T, dX))
    u = np.einsum("tij,ntj->nti", K, x) + k
    lin = fit_policy_linearization(x, u, policy_var=np.full(dU, 0.01), prior_strength=1e-3)
    assert np.abs(lin.K - K).max() < 1e-2 and np.abs(lin.k - k).max() < 1e-2
    assert np.allclose(np.diagonal(lin.pol_covar, axis1=1, axis2=2), 0.01, atol=1e-3)
