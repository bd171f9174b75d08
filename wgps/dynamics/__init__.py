"""Linear-Gaussian dynamics for the trajectory optimiser: analytic, fitted, analytic+fitted.

:func:`make_dynamics` is the one way to get a model; the algorithm never asks which kind it got.
"""

from __future__ import annotations

import importlib

from wgps.dynamics.base import Dynamics, DynamicsError, LinearDynamics

#: ``dynamics.kind`` -> (module, class) of its implementation.
KINDS = {
    "analytic": ("wgps.dynamics.analytic", "AnalyticDynamics"),
    "fitted": ("wgps.dynamics.fitted", "FittedDynamics"),
    "analytic+fitted": ("wgps.dynamics.fitted", "AnalyticFittedDynamics"),
}


def dynamics_class(kind: str) -> type[Dynamics]:
    """The implementation of ``dynamics.kind = kind`` (imported on demand: the analytic one needs Warp)."""
    if kind not in KINDS:
        raise DynamicsError(f"unknown dynamics kind {kind!r}: expected one of {', '.join(KINDS)}")
    module, name = KINDS[kind]
    return getattr(importlib.import_module(module), name)


def make_dynamics(cfg, world, horizon: int | None = None) -> Dynamics:
    """The dynamics ``cfg.dynamics.kind`` names, linearising ``world``'s step (a World of the object),
    for trajectories of ``horizon`` steps (default ``cfg.sim.horizon``)."""
    return dynamics_class(cfg.dynamics.kind).build(cfg, world, horizon or cfg.sim.horizon)


__all__ = ["KINDS", "Dynamics", "DynamicsError", "LinearDynamics", "dynamics_class", "make_dynamics"]
