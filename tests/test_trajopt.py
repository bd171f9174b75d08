"""Trajectory optimisation: LQR = Riccati, the KL bound, cost derivatives, a tiny run lowers the cost."""

from __future__ import annotations

import numpy as np
import pytest

from wgps.controller import LinearGaussianController
from wgps.cost import CostConfig, GraspCost
from wgps.dynamics.base import LinearDynamics
from wgps.trajopt import TrajInfo, TrajOptConfig, backward, forward, kl_divergence, update


def linear_problem(T=8, dX=4, dU=2, seed=0):
    rng = np.random.default_rng(seed)
    A = np.eye(dX) + 0.1 * rng.normal(size=(dX, dX))
    B = 0.3 * rng.normal(size=(dX, dU))
    Q = np.diag(rng.uniform(0.5, 2.0, dX))
    R = np.diag(rng.uniform(0.1, 1.0, dU))
    Fm = np.tile(np.concatenate([A, B], axis=1), (T, 1, 1))
    dyn = LinearDynamics(Fm, np.zeros((T, dX)), np.tile(1e-4 * np.eye(dX), (T, 1, 1)))
    Cm = np.tile(np.block([[Q, np.zeros((dX, dU))], [np.zeros((dU, dX)), R]]), (T, 1, 1))
    info = TrajInfo(dyn, Cm, np.zeros((T, dX + dU)), np.zeros(T), rng.normal(size=dX), 1e-3 * np.eye(dX))
    return A, B, Q, R, info


def test_lqr_equals_riccati():
    T, dX, dU = 8, 4, 2
    A, B, Q, R, info = linear_problem(T, dX, dU)
    # A reference with a huge covariance: its KL term is negligible.
    ref = LinearGaussianController(np.zeros((T, dU, dX)), np.zeros((T, dU)), np.tile(1e8 * np.eye(dU), (T, 1, 1)))
    ctrl, _ = backward(info, ref, 1e-8, TrajOptConfig())
    P = Q.copy()
    for t in range(T - 1, -1, -1):
        if t == T - 1:
            K = np.zeros((dU, dX))  # last step: only the action cost acts
            P = Q
        else:
            K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
            P = Q + A.T @ P @ A + A.T @ P @ B @ K
            P = 0.5 * (P + P.T)
        assert np.allclose(ctrl.K[t], K, atol=1e-6)
    assert np.allclose(ctrl.k, 0.0, atol=1e-9)


@pytest.mark.parametrize("step_mult", [0.1, 1.0])
def test_kl_constraint_met(step_mult):
    T, dX, dU = 8, 4, 2
    _, _, _, _, info = linear_problem(T, dX, dU, seed=1)
    rng = np.random.default_rng(2)
    ref = LinearGaussianController(
        0.1 * rng.normal(size=(T, dU, dX)), rng.normal(size=(T, dU)), np.tile(np.eye(dU), (T, 1, 1))
    )
    cfg = TrajOptConfig(kl_step=0.05)
    ctrl, eta, kl, eps = update(info, ref, step_mult, cfg)
    assert abs(kl - eps) < 0.1 * eps
    mu, sigma = forward(ctrl, info)
    assert kl == pytest.approx(kl_divergence(mu, sigma, ctrl, ref))


def test_cost_derivatives_match_finite_differences():
    rng = np.random.default_rng(0)
    cost = GraspCost(CostConfig(final_multiplier=3.0))
    x = rng.normal(0, 0.05, size=(2, 4, 32))
    u = rng.normal(0, 1.0, size=(2, 4, 7))
    ex = cost.eval(x, u)
    eps = 1e-6
    for i in [0, 14, 17, 22, 25]:
        d = np.zeros(32)
        d[i] = eps
        lp, lm = cost.eval(x + d, u), cost.eval(x - d, u)
        assert np.allclose((lp.l - lm.l) / (2 * eps), ex.lx[..., i], rtol=1e-5, atol=1e-6)
        assert np.allclose((lp.lx - lm.lx) / (2 * eps), ex.lxx[..., i], rtol=1e-4, atol=1e-4)
    for j in range(7):
        d = np.zeros(7)
        d[j] = eps
        lp, lm = cost.eval(x, u + d), cost.eval(x, u - d)
        assert np.allclose((lp.l - lm.l) / (2 * eps), ex.lu[..., j], rtol=1e-5, atol=1e-6)
        assert np.allclose((lp.lu - lm.lu) / (2 * eps), ex.luu[..., j], rtol=1e-5, atol=1e-5)
    # Gauss-Newton: same gradient, the exact Hessian less the log term's rank-one negative part: PSD.
    gn = cost.eval(x, u, gauss_newton=True)
    assert np.allclose(gn.lx, ex.lx)
    assert np.linalg.eigvalsh(gn.lxx).min() >= 0.0 > np.linalg.eigvalsh(ex.lxx).min()
    # The absolute-coordinate quadratic reproduces the cost at the samples' own (x, u).
    Cm, cv, cc, l = cost.quadratic(x[:1], u[:1])
    xu = np.concatenate([x[0], u[0]], axis=1)
    q = 0.5 * np.einsum("ti,tij,tj->t", xu, Cm, xu) + np.sum(xu * cv, axis=1) + cc
    assert np.allclose(q, l[0])
    assert np.allclose(cost.grasp_term(np.array([True, False])), [-10.0, 1.0])


def test_tiny_trajopt_run_lowers_cost(tmp_path):
    from wgps.algorithm import TrajOptAlgorithm
    from wgps.config import WorldConfig, load_config

    cfg = load_config(
        WorldConfig,
        None,
        [
            "sim.horizon=12",
            "scene.conditions=[[0.0, 0.0, 0.0]]",
            "algorithm.samples_per_condition=3",
            "grasp.close_steps=2",
            "grasp.return_steps=2",
            "grasp.hold_steps=1",
        ],
    )
    algo = TrajOptAlgorithm(cfg)
    first = algo.iteration(0)
    second = algo.iteration(1)
    third = algo.iteration(2)
    assert third.mean_cost < first.mean_cost
    assert third.final_eef_distance_m < first.final_eef_distance_m
    assert second.samples_used == 6
