"""Wall time of MDGPS training per phase: one iteration of each kind, and the whole default schedule.

    wgps bench train [--config configs/mdgps_cylinder.toml] [--workers N | --worker-counts 1,2] [--json]
    wgps bench train --run runs/mdgps_cylinder [--json]     # a finished run's measured phases

Without ``--run`` it times the vision pre-training (or loads it if ``vision.dir`` already holds it:
then its recorded training time is used), the first iteration (controllers' samples, two S-steps),
a frozen-conv iteration and a full-training iteration of the config, and estimates the schedule
as setup + first + (frozen_conv_iterations - 1) x frozen + (iterations - frozen_conv_iterations) x full.

It measures on ``--workers`` workers (default 1); ``--worker-counts 1,2`` measures the iterations once per
worker count (:mod:`wgps.workers`; the same
samples and numbers each time) and reports each phase's speed-up over one worker: ``workers`` is the
wall time of the jobs (sampling, grasps and linearisation on every worker); ``sample``, ``grasp`` and
``dynamics`` add up the jobs' own times, so on several workers they exceed the wall time. The first
iteration with Ray includes starting it and building the actors' Worlds.
"""

from __future__ import annotations

import csv
import json
import tempfile
import time
from pathlib import Path

from wgps.config import WorldConfig, load_config

SHARED = {"config": "configs/mdgps_cylinder.toml", "workers": 1, "ray_address": ""}
OVERRIDES = True

PHASES = ("t_sample", "t_grasp", "t_dynamics", "t_workers", "t_policy_fit", "t_trajopt", "t_sstep", "t_total")


def _table(rows: dict[str, dict[str, float]]) -> str:
    cols = list(next(iter(rows.values())))
    lines = ["| | " + " | ".join(c.removeprefix("t_") for c in cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for name, r in rows.items():
        lines.append(f"| {name} | " + " | ".join(f"{r[c]:.2f}" for c in cols) + " |")
    return "\n".join(lines)


def from_run(run: Path) -> dict:
    with open(run / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    result = json.loads((run / "result.json").read_text()) if (run / "result.json").is_file() else {}
    kinds = {
        "frozen conv": [r for r in rows if r["conv_trained"] == "False"],
        "full training": [r for r in rows if r["conv_trained"] == "True"],
    }
    per_iteration = {
        k: {p: sum(float(r.get(p) or 0.0) for r in v) / len(v) for p in PHASES} for k, v in kinds.items() if v
    }
    return {
        "run": str(run),
        "iterations": len(rows),
        "per_iteration_mean_s": per_iteration,
        "seconds": result.get("seconds", {}),
    }


def measure(config: str, overrides: list[str], workers: int = 1, ray_address: str = "", verbose: bool = False) -> dict:
    # deferred: torch and the simulator load only when the benchmark runs, not for --help
    import torch

    # deferred: torch and the simulator load only when the benchmark runs, not for --help
    from wgps.mdgps import MDGPSAlgorithm
    from wgps.policy.vision import pretrained_vision
    from wgps.workers import Pool

    torch.set_num_threads(2)
    cfg = load_config(WorldConfig, config, overrides)
    t0 = time.perf_counter()
    vision, metrics, seconds = pretrained_vision(cfg)
    vision_s = seconds["dataset"] + (seconds["vision"] or metrics.get("train_seconds", 0.0))
    t1 = time.perf_counter()
    pool = Pool(cfg, workers, ray_address, log_to_driver=verbose)
    algo = MDGPSAlgorithm(cfg, vision=vision, progress=True, pool=pool)
    build_s = time.perf_counter() - t1
    a = cfg.algorithm
    first = algo.iteration(0)  # from the controllers, with the extra catch-up S-step
    frozen = algo.iteration(1) if a.frozen_conv_iterations > 1 else first
    full = algo.iteration(max(2, a.frozen_conv_iterations))  # an index past the frozen ones: the whole network trains
    with tempfile.TemporaryDirectory() as tmp:
        t2 = time.perf_counter()
        algo.evaluate(recording_dir=Path(tmp))
        eval_s = time.perf_counter() - t2
    pool.close()
    n_full = a.iterations - a.frozen_conv_iterations
    per = {
        name: {p: getattr(st, p) for p in PHASES}
        for name, st in (("first", first), ("frozen conv", frozen), ("full training", full))
    }
    n_frozen = max(0, a.frozen_conv_iterations - 1)
    total = vision_s + build_s + first.t_total + n_frozen * frozen.t_total + n_full * full.t_total + eval_s
    return {
        "config": config,
        "workers": workers,
        "per_iteration_s": per,
        "vision_s": vision_s,
        "world_build_s": build_s,
        "evaluation_s": eval_s,
        "schedule": f"{a.frozen_conv_iterations} frozen + {n_full} full",
        "estimated_total_s": total,
        "measured_since_start_s": time.perf_counter() - t0,
    }


def add_arguments(p) -> None:
    p.add_argument("--run", type=Path, default=None, help="summarise a finished run instead of measuring")
    p.add_argument(
        "--worker-counts", default="", help="measure once per worker count, e.g. 1,2, and the speed-ups over the first"
    )
    p.add_argument("--json", action="store_true")


def run(args) -> int:
    counts = [int(c) for c in args.worker_counts.split(",") if c.strip()]
    if not args.run and len(counts) > 1:
        return _compare(args, counts)
    if args.run:
        out = from_run(args.run)
    else:
        out = measure(
            args.config, args.overrides, counts[0] if counts else args.workers, args.ray_address, args.verbose
        )
    if args.json:
        print(json.dumps(out, indent=1))
        return 0
    per = out.get("per_iteration_s") or out["per_iteration_mean_s"]
    print("wall time per iteration [s]:\n" + _table(per))
    if args.run:
        print("\nwhole run [s]: " + ", ".join(f"{k} {v:.0f}" for k, v in out["seconds"].items()))
    else:
        print(
            f"\nvision {out['vision_s']:.0f} s, worlds {out['world_build_s']:.0f} s, evaluation "
            f"{out['evaluation_s']:.0f} s; "
            f"schedule {out['schedule']}: estimated {out['estimated_total_s'] / 60:.1f} min in all"
        )
    return 0


def _compare(args, counts: list[int]) -> int:
    """Each worker count measured in turn (the same iterations and numbers), and the speed-ups over the first."""
    runs = {n: measure(args.config, args.overrides, n, args.ray_address, args.verbose) for n in counts}
    base = runs[counts[0]]["per_iteration_s"]
    speedup = {
        n: {kind: {p: base[kind][p] / r["per_iteration_s"][kind][p] for p in ("t_workers", "t_total")} for kind in base}
        for n, r in runs.items()
    }
    if args.json:
        print(json.dumps({"runs": runs, "speedup_over_first": speedup}, indent=1))
        return 0
    for n, r in runs.items():
        print(f"\n{n} worker(s): wall time per iteration [s]:\n" + _table(r["per_iteration_s"]))
    rows = {
        f"{n} workers, {kind}": {"t_workers": s["t_workers"], "t_total": s["t_total"]}
        for n, per in speedup.items()
        for kind, s in per.items()
    }
    print(f"\nspeed-up over {counts[0]} worker(s):\n" + _table(rows))
    return 0
