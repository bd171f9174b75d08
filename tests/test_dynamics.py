"""Dynamics: analytic Jacobians against finite differences, fitted recovery, interface, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import make_world

from wgps.config import DynamicsConfig
from wgps.dynamics.base import DynamicsError, LinearDynamics
from wgps.dynamics.fitted import FittedDynamics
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


@pytest.mark.parametrize("kind", ["analytic", "fitted", "analytic+fitted"])
def test_interface_shapes(kind, short_samples):
    from wgps.config import WorldConfig, load_config
    from wgps.dynamics import make_dynamics

    cfg = load_config(WorldConfig, None, [f"dynamics.kind={kind}", "dynamics.min_samples_per_cluster=5"])
    dyn = make_dynamics(cfg, make_world(1), T).fit(short_samples)
    assert isinstance(dyn, LinearDynamics)
    assert dyn.Fm.shape == (T, 32, 39) and dyn.fv.shape == (T, 32) and dyn.dyn_covar.shape == (T, 32, 32)
    assert dyn.Fm.dtype == dyn.fv.dtype == dyn.dyn_covar.dtype == np.float64
    assert np.all(np.linalg.eigvalsh(dyn.dyn_covar) > -1e-9)


def test_too_few_samples(short_samples):
    with pytest.raises(DynamicsError, match="at least 2 sample trajectories"):
        FittedDynamics().fit(short_samples.take(slice(0, 1)))
    with pytest.raises(DynamicsError, match="the mixture prior needs at least 40"):
        FittedDynamics().fit(short_samples)  # 3 x 5 transitions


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
