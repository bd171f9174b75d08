"""Trajectory optimisation: LQR = Riccati, the KL bound, the step-size rule, cost derivatives, a tiny run."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import linear_problem

from wgps.controller import LinearGaussianController
from wgps.cost import CostConfig, GraspCost
from wgps.trajopt import (
    TrajOptConfig,
    backward,
    estimate_cost,
    forward,
    kl_divergence,
    new_step_multiplier,
    update,
)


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


def _problem_and_reference():
    """A linear-quadratic problem (T 8, dX 4, dU 2), a random reference controller and a KL step of 0.05."""
    T, dX, dU = 8, 4, 2
    _, _, _, _, info = linear_problem(T, dX, dU, seed=1)
    rng = np.random.default_rng(2)
    ref = LinearGaussianController(
        0.1 * rng.normal(size=(T, dU, dX)), rng.normal(size=(T, dU)), np.tile(np.eye(dU), (T, 1, 1))
    )
    return info, ref, TrajOptConfig(kl_step=0.05)


@pytest.mark.parametrize("step_mult", [0.1, 1.0])
def test_kl_constraint_met(step_mult):
    info, ref, cfg = _problem_and_reference()
    ctrl, eta, kl, eps = update(info, ref, step_mult, cfg)
    assert abs(kl - eps) < 0.1 * eps
    mu, sigma = forward(ctrl, info)
    assert kl == pytest.approx(kl_divergence(mu, sigma, ctrl, ref))


def test_a_larger_kl_bound_improves_the_expected_cost_more():
    info, ref, cfg = _problem_and_reference()
    costs = [estimate_cost(ref, info)] + [estimate_cost(update(info, ref, m, cfg)[0], info) for m in (0.1, 1.0, 3.0)]
    assert costs == sorted(costs, reverse=True) and costs[-1] < 0.8 * costs[0]  # measured: 98.5, 89.0, 71.6, 58.7


@pytest.mark.parametrize(
    "actual, factor",
    [
        (90.0, 5.0),  # the improvement came as predicted: grow (at most 5x per iteration)
        (80.0, 5.0),  # better than predicted: grow
        (92.0, 2.5),  # 8 of the predicted 10: predicted / (2 (predicted - actual)) = 10 / 4
        (95.0, 1.0),  # half the predicted improvement: keep the step
        (100.0, 0.5),  # no improvement: shrink
        (110.0, 0.25),  # worse than before: shrink more
        (1e4, 0.1),  # far worse: shrink, but at most 10x per iteration
    ],
)
def test_step_multiplier_follows_how_well_the_improvement_was_predicted(actual, factor):
    # previous cost 100, predicted 90: a predicted improvement of 10.
    assert new_step_multiplier(100.0, 90.0, actual, 1.0, TrajOptConfig()) == pytest.approx(factor)
    assert new_step_multiplier(100.0, 90.0, actual, 0.4, TrajOptConfig()) == pytest.approx(0.4 * factor)


def test_step_multiplier_shrinks_when_the_model_predicts_no_improvement():
    # The new controller is predicted worse than the old one: the model is not to be trusted.
    assert new_step_multiplier(100.0, 110.0, 105.0, 1.0, TrajOptConfig()) == pytest.approx(0.1)
    assert new_step_multiplier(100.0, 110.0, 120.0, 1.0, TrajOptConfig()) == pytest.approx(0.1)


def test_step_multiplier_is_clipped_to_its_bounds():
    cfg = TrajOptConfig()  # min_step_mult 0.01, max_step_mult 10
    assert new_step_multiplier(100.0, 90.0, 90.0, 4.0, cfg) == pytest.approx(cfg.max_step_mult)  # 20 -> 10
    assert new_step_multiplier(100.0, 90.0, 1e4, 0.05, cfg) == pytest.approx(cfg.min_step_mult)  # 0.005 -> 0.01
    narrow = TrajOptConfig(min_step_mult=0.5, max_step_mult=2.0)
    assert new_step_multiplier(100.0, 90.0, 90.0, 1.0, narrow) == pytest.approx(2.0)
    assert new_step_multiplier(100.0, 90.0, 100.0, 1.0, narrow) == pytest.approx(0.5)
    assert new_step_multiplier(100.0, 90.0, 95.0, 1.0, narrow) == pytest.approx(1.0)  # inside: untouched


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


@pytest.mark.slow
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
    before = algo.evaluate()["final_eef_distance_m"]
    first = algo.iteration(0)
    second = algo.iteration(1)
    third = algo.iteration(2)
    assert third.mean_cost < first.mean_cost
    # In 12 steps (0.3 s) the action noise moves the gripper about as much as 3 iterations do: the
    # noise-free rollouts of the initial and the improved controllers tell them apart.
    assert algo.evaluate()["final_eef_distance_m"] < before
    assert second.samples_used == 6


def test_a_failed_c_step_keeps_that_conditions_controller(monkeypatch, capsys):
    """An LQR that cannot be solved for one condition (seen on a tape Jacobian repaired over 23 of 99
    steps) leaves that condition's controller as it was, says so, and the iteration goes on."""
    import wgps.algorithm
    from wgps.algorithm import TrajOptAlgorithm
    from wgps.config import WorldConfig, load_config
    from wgps.trajopt import TrajOptError

    cfg = load_config(
        WorldConfig,
        None,
        [
            "sim.horizon=8",
            "scene.conditions=[[0.0, 0.0, 0.0], [0.02, 0.0, 0.5]]",
            "algorithm.samples_per_condition=2",
            "grasp.close_steps=2",
            "grasp.return_steps=2",
            "grasp.hold_steps=1",
        ],
    )
    algo = TrajOptAlgorithm(cfg)
    before = [s.controller for s in algo.states]
    real_update, calls = wgps.algorithm.update, []

    def first_fails(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            raise TrajOptError("LQR backward pass: Q_uu is not positive definite even at eta = 1e+16")
        return real_update(*args, **kwargs)

    monkeypatch.setattr(wgps.algorithm, "update", first_fails)
    stats = algo.iteration(0)
    assert stats.cstep_kept == 1 and np.isfinite(stats.kl)
    assert algo.states[0].controller is before[0] and algo.states[1].controller is not before[1]
    assert "condition 0 (the stage's object) keeps its controller at iteration 0" in capsys.readouterr().err
