"""Trajectory optimisation alone on analytic, fitted and analytic+fitted dynamics: success against samples and seconds.

    wgps compare-dynamics trajopt [--config configs/trajopt_cylinder.toml] [--objects cylinder,nut]
                                  [--kinds analytic,fitted,analytic+fitted] [--samples 2,3,5,10,20]
                                  [--seeds 0,1,2] [--placements fixed,random] [--target 0.75] [--fresh]
                                  [--workers N] [--out runs/compare_dynamics/trajopt] [--section.key VALUE ...]

Every combination of ``--objects``, ``--kinds``, ``--samples`` (per condition and iteration),
``--seeds`` and ``--placements`` is one cell: a training of the C-step alone (no policy) for
``algorithm.iterations`` iterations from the config's conditions (``fixed``) or as many placements
drawn afresh every iteration (``random``, within ``algorithm.placement_spread``; :mod:`wgps.dynamics_comparison`).
Only the dynamics kind differs between cells of one object, sample count, seed and placements.

Per cell and iteration: the samples' grasp success and final eef distance, the samples drawn, and the
wall time of sampling, the grasp routine, the linearisation (with the cost expansion) and the C-step;
at the end a noise-free rollout of each final controller. Writes ``iterations.csv``, ``summary.csv``,
``compare_trajopt.md`` (95% intervals; the fewest samples at which each fitted kind is not shown below
analytic; the time to ``--target`` success) and ``trajopt_<object>_<placements>.png`` (success against
samples drawn and against seconds).

The cells run on ``--workers`` processes (Ray actors, one cell each at a time; the numbers do not depend
on their count), and each is kept in ``<out>/cells.json`` as soon as it ends, keyed by its config, the
stage and object files, the code and the libraries: a killed comparison resumes where it stopped, and a
grown grid runs only its new cells (``--fresh``: all again). Wall times are comparable between cells run
on one core each with nothing else running. ``--smoke``: one iteration of T = 20 at one condition, two
kinds, 3 samples.
"""

from __future__ import annotations

import dataclasses
import math
import shlex
import sys
from pathlib import Path

from tqdm import tqdm

from wgps.config import WorldConfig, load_config
from wgps.dynamics_comparison import KINDS, Cell, run_cells, write_report
from wgps.errors import WgpsError
from wgps.evaluate.cache import CellCache
from wgps.files import writable_folder

SHARED = {
    "config": "configs/trajopt_cylinder.toml",
    "out": Path("runs/compare_dynamics/trajopt"),
    "workers": None,
    "ray_address": "",
    "smoke": False,
}
OVERRIDES = True

PLACEMENTS = ("fixed", "random")


def _list(text: str, kind, flag: str, allowed=None) -> list:
    try:
        values = [kind(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise WgpsError(f"{flag} takes a comma-separated list of {kind.__name__}s, got {text!r}") from None
    bad = [v for v in values if allowed is not None and v not in allowed]
    if bad or not values:
        raise WgpsError(f"{flag}: {bad[0] if bad else 'nothing given'!r} is none of {', '.join(map(str, allowed))}")
    return values


def add_arguments(p) -> None:
    p.add_argument("--objects", default="cylinder,nut", help="objects (catalogue names or mesh/USD paths)")
    p.add_argument("--kinds", default=",".join(KINDS), help="dynamics kinds (dynamics.kind)")
    p.add_argument("--samples", default="2,3,5,10,20", help="samples per condition and iteration")
    p.add_argument("--seeds", default="0,1,2", help="training seeds")
    p.add_argument("--placements", default=",".join(PLACEMENTS), help="fixed (the config's conditions), random")
    p.add_argument("--target", type=float, default=0.75, help="success whose time to reach is reported")
    p.add_argument("--fresh", action="store_true", help="run every cell again, ignoring cells.json")


def run(args) -> int:
    base = load_config(WorldConfig, args.config, args.overrides)
    objects = _list(args.objects, str, "--objects")
    kinds = _list(args.kinds, str, "--kinds", KINDS)
    samples = _list(args.samples, int, "--samples")
    seeds = _list(args.seeds, int, "--seeds")
    placements = _list(args.placements, str, "--placements", PLACEMENTS)
    if min(samples) < 2:
        raise WgpsError("--samples: a condition needs at least 2 samples (the C-step's covariance)")
    if args.smoke:
        objects, kinds, samples, seeds, placements = objects[:1], ["analytic", "fitted"], [3], seeds[:1], ["fixed"]
        base = dataclasses.replace(
            base,
            sim=dataclasses.replace(base.sim, horizon=20),
            scene=dataclasses.replace(base.scene, conditions=base.scene.conditions[:1]),
            algorithm=dataclasses.replace(base.algorithm, iterations=1),
        )
    writable_folder(args.out, "--out")  # before any compute
    cells = [Cell(o, k, n, s, p) for o in objects for p in placements for n in samples for s in seeds for k in kinds]
    # deferred: the feasibility check (pxr) and the workers (Warp, Newton, Ray) load when the command runs
    from wgps.train import check_training_task
    from wgps.workers import Pool

    for o in objects:
        for p in placements:
            check_training_task(Cell(o, kinds[0], samples[0], seeds[0], p).config(base))
    cache = CellCache(args.out / "cells.json", fresh=args.fresh, payload="run")
    bar = tqdm(total=len(cells), desc="cells", unit="cell")

    def done(cell: Cell, reused: bool) -> None:
        bar.update()
        bar.set_postfix_str(("cached: " if reused else "") + cell.label())

    pool = Pool(base, args.workers, args.ray_address, log_to_driver=args.verbose)
    try:
        outcomes = run_cells(base, cells, cache, pool, on_done=done)
    finally:
        bar.close()
        pool.close()
    command = "wgps compare-dynamics trajopt " + shlex.join(sys.argv[3:] if len(sys.argv) > 3 else [])
    text = write_report(outcomes, args.out, args.target, command.strip())
    print(text)
    print(f"\n{cache.measured} cells run, {cache.reused} from {args.out}/cells.json; wrote {args.out}")
    if args.smoke:
        figures = [r[k] for o in outcomes.values() for r in o["iterations"] for k in ("mean_cost", "t_total")]
        if not all(math.isfinite(v) for v in figures):
            print("smoke: a figure is not finite", file=sys.stderr)
            return 1
    return 0
