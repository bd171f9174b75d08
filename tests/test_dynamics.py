"""Dynamics: analytic Jacobians against finite differences, fitted and analytic+fitted against known linear
systems, every kind predicting sampled steps, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import make_world

from wgps.config import DynamicsConfig
from wgps.dynamics.base import DynamicsError, LinearDynamics
from wgps.dynamics.fitted import AnalyticFittedDynamics, FittedDynamics
from wgps.samples import Samples

T = 6


@pytest.fixture(scope="module")
def short_samples():
    """3 trajectories of T steps under random torques (free space)."""
    from wgps.controller import LinearGaussianController
    from wgps.sampling import sample
    from wgps.world import DX

    world = make_world(3)
    ctrl = LinearGaussianController(np.zeros((T, 7, DX)), np.zeros((T, 7)), np.tile(4.0 * np.eye(7), (T, 1, 1)))
    return sample(world, ctrl, np.zeros((3, 3)), np.zeros(3, dtype=int), np.random.default_rng(0))


@pytest.mark.slow
def test_tape_jacobian_matches_central_differences(short_samples):
    from wgps.dynamics.analytic import StepLinearizer

    world = make_world(1)
    x, u = short_samples.x[0, :-1], short_samples.u[0, :-1]
    x_next, F = StepLinearizer(world, T - 1, "tape").linearize(x, u, np.zeros(3))
    assert np.abs(x_next - short_samples.x[0, 1:]).max() < 5e-3  # same step as the world's
    eps = 3e-3
    _, Fp = StepLinearizer(world, T - 1, "fd", fd_eps=eps).linearize(x, u, np.zeros(3))
    _, Fn = StepLinearizer(world, T - 1, "fd", fd_eps=-eps).linearize(x, u, np.zeros(3))
    Fc = 0.5 * (Fp + Fn)
    cols = list(range(14)) + list(range(32, 39))
    err = np.abs(F[:, :, cols] - Fc[:, :, cols]).max() / np.abs(Fc[:, :, cols]).max()
    assert err < 1e-3
    assert np.all(F[:, :, 14:32] == 0.0)  # eef terms are functions of (q, qdot)


@pytest.mark.slow
def test_captured_backward_passes_give_the_tapes_jacobians(short_samples):
    """With sim.graph_capture the tape's backward passes are captured on the second linearisation and
    replayed after: on other states and torques the replay gives the plain backward passes' numbers."""
    from wgps.dynamics.analytic import StepLinearizer

    captured = StepLinearizer(make_world(1), T - 1, "tape")
    plain = StepLinearizer(make_world(1, "sim.graph_capture=false"), T - 1, "tape")
    placements = [np.zeros(3), np.array([0.04, -0.03, 0.5])]  # conditions share a linearizer
    for i, n in enumerate((0, 1, 2, 0)):  # plain, captured, replayed twice (each must clear the last's gradients)
        x, u, where = short_samples.x[n, :-1], short_samples.u[n, :-1], placements[i % 2]
        got, want = captured.linearize(x, u, where), plain.linearize(x, u, where)
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1]), i
    assert captured._backward_graph is not None and plain._backward_graph is None


def test_fitted_recovers_linear_system():
    rng = np.random.default_rng(0)
    dX, dU, steps, N = 4, 2, 20, 30
    A = np.eye(dX) + 0.05 * rng.normal(size=(dX, dX))
    B = 0.1 * rng.normal(size=(dX, dU))
    c = 0.01 * rng.normal(size=dX)
    x = np.zeros((N, steps, dX))
    u = rng.normal(size=(N, steps, dU))
    x[:, 0] = rng.normal(size=(N, dX))
    for t in range(steps - 1):
        x[:, t + 1] = x[:, t] @ A.T + u[:, t] @ B.T + c + 1e-3 * rng.normal(size=(N, dX))
    dyn = FittedDynamics(DynamicsConfig(kind="fitted", buffer_trajectories=N)).fit(Samples(x, u))
    assert np.abs(dyn.Fm[:-1, :, :dX] - A).max() < 5e-3
    assert np.abs(dyn.Fm[:-1, :, dX:] - B).max() < 5e-3
    assert np.abs(dyn.fv[:-1] - c).max() < 5e-3
    noise_std = np.sqrt(np.diagonal(dyn.dyn_covar[:-1], axis1=1, axis2=2))
    assert np.all((0.5e-3 < noise_std) & (noise_std < 2e-3))  # true 1e-3, inflated a little by the prior


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["analytic", "fitted", "analytic+fitted"])
def test_every_kind_predicts_the_sampled_steps(kind, short_samples):
    from wgps.config import WorldConfig, load_config
    from wgps.dynamics import make_dynamics

    cfg = load_config(WorldConfig, None, [f"dynamics.kind={kind}", "dynamics.min_samples_per_cluster=5"])
    dyn = make_dynamics(cfg, make_world(1), T).fit(short_samples)
    assert dyn.Fm.shape == (T, 32, 39) and dyn.fv.shape == (T, 32) and dyn.dyn_covar.shape == (T, 32, 32)
    assert dyn.Fm.dtype == dyn.fv.dtype == dyn.dyn_covar.dtype == np.float64
    x, u = short_samples.x, short_samples.u
    pred = np.stack([dyn.predict(x[:, t], u[:, t], t) for t in range(T - 1)], axis=1)
    residual = pred - x[:, 1:]
    # One-step predictions within a few % of the state's change (measured: analytic 2.1 %, fitted ~0,
    # analytic+fitted 1.6 %); a transposed or mis-indexed Jacobian is off by ~100 %.
    assert np.linalg.norm(residual) < 0.05 * np.linalg.norm(x[:, 1:] - x[:, :-1])
    # The noise model is not overconfident about these residuals, and it is a covariance.
    msr = np.mean(np.sum(residual**2, axis=-1))
    assert np.trace(dyn.dyn_covar[:-1], axis1=1, axis2=2).mean() > 0.5 * msr
    assert np.all(np.linalg.eigvalsh(dyn.dyn_covar) > -1e-9)
    # The last step has no successor: it repeats the one before.
    assert np.array_equal(dyn.Fm[-1], dyn.Fm[-2]) and np.array_equal(dyn.fv[-1], dyn.fv[-2])


def test_too_few_samples():
    rng = np.random.default_rng(0)
    samples = Samples(rng.normal(size=(3, T, 32)), rng.normal(size=(3, T, 7)))
    with pytest.raises(DynamicsError, match="at least 2 sample trajectories"):
        FittedDynamics().fit(samples.take(slice(0, 1)))
    with pytest.raises(DynamicsError, match="the mixture prior needs at least 40"):
        FittedDynamics().fit(samples)  # 3 x 5 transitions
    with pytest.raises(DynamicsError, match="at least 2 sample trajectories"):
        AnalyticFittedDynamics(_FakeAnalytic(*_hybrid_system()[2:])).fit(samples.take(slice(0, 1)))


def test_unknown_dynamics_kind_names_the_choices():
    from wgps.dynamics import dynamics_class

    assert dynamics_class("analytic+fitted") is AnalyticFittedDynamics
    with pytest.raises(DynamicsError, match="unknown dynamics kind 'gmm'.*analytic, fitted, analytic\\+fitted"):
        dynamics_class("gmm")


# -- analytic+fitted around a known linear system ----------------------------------------------------

HX, HU, HT = 4, 2, 6


def _hybrid_system(seed=0):
    """(true [A B], true c, a wrong "analytic" [A B], its wrong offset): a time-invariant linear system."""
    rng = np.random.default_rng(seed)
    F_true = np.concatenate([np.eye(HX) + 0.1 * rng.normal(size=(HX, HX)), 0.5 * rng.normal(size=(HX, HU))], axis=1)
    c_true = 0.1 * rng.normal(size=HX)
    return F_true, c_true, F_true + 0.3 * rng.normal(size=F_true.shape), c_true + 0.2


class _FakeAnalytic:
    """Stands in for AnalyticDynamics: its fit returns the same given LinearDynamics whatever the samples."""

    def __init__(self, Fm, fv, var=1e-4):
        self.prior = LinearDynamics(
            np.tile(Fm, (HT, 1, 1)), np.tile(fv, (HT, 1)), np.tile(var * np.eye(HX), (HT, 1, 1))
        )
        self.seen = []

    def fit(self, samples):
        self.seen.append(samples)
        return self.prior


def _linear_samples(F, c, N, seed, noise=1e-3, u=None):
    rng = np.random.default_rng(seed)
    x = np.zeros((N, HT, HX))
    x[:, 0] = rng.normal(size=(N, HX))
    u = rng.normal(size=(N, HT, HU)) if u is None else np.broadcast_to(u, (N, HT, HU)).copy()
    for t in range(HT - 1):
        x[:, t + 1] = np.concatenate([x[:, t], u[:, t]], axis=1) @ F.T + c + noise * rng.normal(size=(N, HX))
    return Samples(x, u)


def _distance(Fm, F):
    """Largest over the steps with a successor of the Frobenius distance of Fm[t] from F."""
    return np.linalg.norm(Fm[:-1] - F, axis=(1, 2)).max()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_analytic_fitted_follows_many_samples_to_the_truth(seed):
    F_true, c_true, F_prior, c_prior = _hybrid_system(seed)
    analytic = _FakeAnalytic(F_prior, c_prior)
    samples = _linear_samples(F_true, c_true, 2000, seed)
    dyn = AnalyticFittedDynamics(analytic, prior_samples=20.0).fit(samples)
    assert analytic.seen == [samples]
    gap = np.linalg.norm(F_true - F_prior)
    assert _distance(dyn.Fm, F_true) < 0.05 * gap  # measured: 0.017 gap
    assert np.abs(dyn.fv[:-1] - c_true).max() < 0.01  # the prior's offset is 0.2 off
    assert np.array_equal(dyn.Fm[-1], dyn.Fm[-2])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_analytic_fitted_stays_near_the_prior_with_few_samples(seed):
    F_true, c_true, F_prior, c_prior = _hybrid_system(seed)
    samples = _linear_samples(F_true, c_true, 3, seed)
    dyn = AnalyticFittedDynamics(_FakeAnalytic(F_prior, c_prior), prior_samples=20.0).fit(samples)
    gap = np.linalg.norm(F_true - F_prior)
    # 3 samples against 20 pseudo-samples: the fit moves only a little towards the data (measured: 0.2-0.35 gap).
    assert _distance(dyn.Fm, F_prior) < 0.5 * gap < _distance(dyn.Fm, F_true)
    # ... and the noise estimate stays near the prior's (1e-4), not the 3 samples' near-zero residuals.
    assert np.diagonal(dyn.dyn_covar, axis1=1, axis2=2).min() > 0.5 * 20 / 23 * 1e-4


def test_analytic_fitted_keeps_a_correct_prior_and_takes_the_noise_from_the_residuals():
    F_true, c_true, _, _ = _hybrid_system(0)
    prior_var, noise = 1e-4, 1e-3
    samples = _linear_samples(F_true, c_true, 400, 0, noise=noise)
    dyn = AnalyticFittedDynamics(_FakeAnalytic(F_true, c_true, prior_var), prior_samples=20.0).fit(samples)
    assert _distance(dyn.Fm, F_true) < 1e-3 and np.abs(dyn.fv[:-1] - c_true).max() < 1e-3
    # The noise: the residuals' (noise^2), shrunk towards the prior's with weight 20 / (400 + 20).
    expect = (400 * noise**2 + 20 * prior_var) / 420
    assert np.allclose(np.diagonal(dyn.dyn_covar[:-1], axis1=1, axis2=2), expect, rtol=0.2)


def test_analytic_fitted_keeps_the_prior_where_the_samples_do_not_explore():
    F_true, c_true, F_prior, c_prior = _hybrid_system(0)
    u = np.zeros((HT, HU))
    u[:, 0] = np.random.default_rng(5).normal(size=HT)  # the same u_0 sequence in every sample...
    u[:, 1] = 0.5  # ...and a constant u_1: no sample tells how u_1 acts
    rng = np.random.default_rng(6)
    u = u + np.concatenate([rng.normal(size=(2000, HT, 1)), np.zeros((2000, HT, 1))], axis=2)
    samples = _linear_samples(F_true, c_true, 2000, 0, u=u)
    dyn = AnalyticFittedDynamics(_FakeAnalytic(F_prior, c_prior), prior_samples=20.0).fit(samples)
    col = HX + 1
    assert np.allclose(dyn.Fm[:-1, :, col], F_prior[:, col])  # unexplored: analytic
    others = [j for j in range(HX + HU) if j != col]
    assert np.abs(dyn.Fm[:-1][:, :, others] - F_true[:, others]).max() < 0.05  # explored: the data's
    # The mean response is the data's all the same: at the samples' mean state and action, the fit
    # predicts their mean next state (up to the prior's 20 / 2020 pull), the analytic model does not.
    x, uu = samples.x, samples.u
    for t in range(HT - 1):
        xm, um, target = x[:, t].mean(axis=0), uu[:, t].mean(axis=0), x[:, t + 1].mean(axis=0)
        prior_err = np.abs(np.r_[xm, um] @ F_prior.T + c_prior - target).max()
        assert np.abs(dyn.predict(xm, um, t) - target).max() < 0.05 * prior_err


@pytest.mark.slow
def test_diverged_tape_steps_are_linearised_by_finite_differences(short_samples, monkeypatch, capfd):
    """A tape step that diverges (here: made to) takes the finite differences' Jacobian there, close to
    what the tape would have given; the other steps keep the tape's."""
    from wgps.dynamics import analytic

    monkeypatch.setattr(analytic, "FD_POINTS", 3)  # the 4 diverged steps: a batch of 3, then 1 padded
    dyn = analytic.AnalyticDynamics(make_world(1), T)
    Fm_tape, _ = dyn.linearize_mean(short_samples)
    tape_linearize = dyn.linearizer.linearize

    def diverging(x, u, condition):
        x_next, F = tape_linearize(x, u, condition)
        F[[0, 2, 3, 4], 0, 0] = [np.nan, np.inf, 1e11, -np.inf]
        return x_next, F

    monkeypatch.setattr(dyn.linearizer, "linearize", diverging)
    Fm, _ = dyn.linearize_mean(short_samples)
    assert dyn.fd_steps == 4 and dyn.repaired_steps == 0
    assert "diverged at t = [0, 2, 3, 4]: those steps by finite differences" in capfd.readouterr().err
    assert np.array_equal(Fm[1], Fm_tape[1])
    cols = list(range(14)) + list(range(32, 39))
    for t in (0, 2, 3, 4):
        err = np.abs(Fm[t][:, cols] - Fm_tape[t][:, cols]).max() / np.abs(Fm_tape[t][:, cols]).max()
        assert 0 < err < 1e-2, t  # one-sided differences at fd_eps = 1e-3
    assert np.all(Fm[:, :, 14:32] == 0.0)


def test_diverged_tape_steps_take_their_neighbours_jacobian():
    from wgps.dynamics.analytic import JACOBIAN_LIMIT, repair_diverged_steps

    F = np.stack([np.full((3, 5), float(t)) for t in range(6)])  # step t's Jacobian is all t
    F[2, 0, 0] = np.nan
    F[3, 1, 4] = 10 * JACOBIAN_LIMIT
    F[5, 2, 2] = -np.inf
    fixed, bad = repair_diverged_steps(F)
    assert bad.tolist() == [2, 3, 5]
    assert [fixed[t, 0, 1] for t in range(6)] == [0, 1, 1, 4, 4, 4]  # nearest good step, earlier on a tie
    assert np.isnan(F[2, 0, 0])  # the input is left alone
    unchanged, none = repair_diverged_steps(F[:2])
    assert len(none) == 0 and np.array_equal(unchanged, F[:2])
    with pytest.raises(DynamicsError, match="every step"):
        repair_diverged_steps(np.full((2, 3, 5), np.nan))
