"""Linear-Gaussian dynamics for the trajectory optimiser: analytic, fitted, analytic+fitted."""

from __future__ import annotations

from wgps.dynamics.base import Dynamics, DynamicsError, LinearDynamics


def make_dynamics(cfg, horizon: int | None = None) -> Dynamics:
    """The dynamics named by ``cfg.dynamics.kind`` for trajectories of ``horizon`` steps."""
    from wgps.dynamics.fitted import AnalyticFittedDynamics, FittedDynamics

    d = cfg.dynamics
    T = horizon or cfg.sim.horizon
    if d.kind == "fitted":
        return FittedDynamics(d, seed=cfg.seed)
    from wgps.dynamics.analytic import AnalyticDynamics

    analytic = AnalyticDynamics(cfg, T, mode=d.analytic_mode, covar_floor=d.covar_floor, fd_eps=d.fd_eps)
    if d.kind == "analytic":
        return analytic
    return AnalyticFittedDynamics(analytic, prior_samples=d.analytic_prior_samples)


__all__ = ["Dynamics", "DynamicsError", "LinearDynamics", "make_dynamics"]
