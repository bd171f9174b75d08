"""Train a policy: vision pre-training, the MDGPS iterations, the trained policy's grasps.

    wgps train [--config CONFIG] [--dynamics KIND] [--out DIR] [--resume] [--seed N] [--workers N]
               [--section.key VALUE ...]

With no arguments it trains the default MDGPS policy on the cylinder (configs/mdgps_cylinder.toml):
vision pre-training (made once, kept under ``vision.dir``), then the MDGPS iterations, then the
trained policy's grasps. ``algorithm.mode = "trajopt"`` improves the linear-Gaussian controllers
alone (the C-step) and evaluates theirs.

The run folder (default ``runs/<config name>[_<dynamics>]``) holds ``config.toml`` (the resolved
config), ``metrics.csv`` (one row per iteration), ``metrics.png``, ``checkpoint.pkl`` (written
atomically after every iteration) and ``result.json``; MDGPS adds ``policy.pt`` (weights, action
variance, observation normalisation, config snapshot, code version) and ``recordings/<object>.usdc``
(the final policy's rollout and grasp; ``<object>`` is a catalogue name or a path's file stem).
``algorithm.objects`` takes catalogue names, mesh/USD paths (anywhere) and generated part sets
("parts-dev", "parts-test": every part of ``scenes/parts/<set>``); a name that is none of these ends
the run before any work. ``--resume`` continues from the last complete iteration, and may extend the
run (``--resume --algorithm.iterations 30``); a folder that holds a run of another config is refused.
``--seed`` sets the config's top-level seed (placements, noise, vision data set). Sampling, grasps
and linearisation run on ``--workers`` processes; the results are the same for any number.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from wgps.config import DynamicsConfig, WorldConfig, load_config
from wgps.dynamics import KINDS

SHARED = {"config": "configs/mdgps_cylinder.toml", "seed": None, "out": None, "workers": None, "ray_address": ""}
OVERRIDES = True


def add_arguments(p) -> None:

    p.add_argument("--dynamics", choices=list(KINDS), default=None, help="shorthand for --dynamics.kind")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last complete iteration")
    p.add_argument("--stop-after", type=int, default=None, help=argparse.SUPPRESS)  # tests: a kill after N iterations


def run(args) -> int:
    overrides = list(args.overrides)
    if args.dynamics:
        overrides.append(f"dynamics.kind={args.dynamics}")
    if args.seed is not None:
        overrides.append(f"seed={args.seed}")
    cfg = load_config(WorldConfig, args.config, overrides)
    # deferred: torch and the simulator load once the config is good (a bad one is refused in a moment)
    from wgps.train import run_training

    default_kind = DynamicsConfig().kind
    name = Path(args.config).stem + (
        "" if cfg.dynamics.kind == default_kind else "_" + cfg.dynamics.kind.replace("+", "_")
    )
    run_training(
        cfg,
        args.out or Path("runs") / name,
        args.resume,
        name=name,
        config_path=args.config,
        stop_after=args.stop_after,
        workers=args.workers,
        ray_address=args.ray_address,
        log_to_driver=args.verbose,
    )
    return 0
