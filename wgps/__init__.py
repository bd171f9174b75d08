"""wgps: visuomotor grasping policies by Guided Policy Search on a differentiable Newton (Warp) simulator.

The public API (the commands of :mod:`wgps.cli` build on it; everything else is implementation)::

    import wgps

    cfg = wgps.load_config(wgps.WorldConfig, "configs/mdgps_cylinder.toml", ["sim.substeps=16"])
    world = wgps.World(cfg, num_worlds=4)             # batched worlds of the task
    dyn = wgps.make_dynamics(cfg, world)              # analytic | fitted | analytic+fitted
    algo, _ = wgps.make_algorithm(cfg)                # trajectory-only or MDGPS
    result = wgps.run_training(cfg, Path("runs/x"))   # what `wgps train` does
    policy, cfg = wgps.load_policy("runs/x")          # a trained policy.pt
    trials = wgps.run_trials(world, policy, conditions, rng)   # N trials of any controller

Names are imported on first use, so ``import wgps`` stays cheap (Warp and torch load when needed).
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "WorldConfig": "wgps.config",
    "load_config": "wgps.config",
    "config_help": "wgps.config",
    "WgpsError": "wgps.errors",
    "World": "wgps.world",
    "random_conditions": "wgps.world",
    "Samples": "wgps.samples",
    "sample": "wgps.sampling",
    "Controller": "wgps.controller",
    "LinearGaussianController": "wgps.controller",
    "make_dynamics": "wgps.dynamics",
    "Algorithm": "wgps.algorithm",
    "make_algorithm": "wgps.train",
    "run_training": "wgps.train",
    "run_trials": "wgps.rollout",
    "OpenLoopPlanner": "wgps.evaluate.baselines",
    "load_policy": "wgps.policy.policy",
    "save_policy": "wgps.policy.policy",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'wgps' has no attribute {name!r}")


def __dir__():
    return __all__
