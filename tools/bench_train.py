"""Wall time of MDGPS training per phase: one iteration of each kind, and the whole default schedule.

    python tools/bench_train.py [--config configs/mdgps_cylinder.toml] [--workers 1,2] [--json]
    python tools/bench_train.py --run runs/mdgps_cylinder [--json]     # a finished run's measured phases

Without ``--run`` it times the vision pre-training (or loads it if ``vision.dir`` already holds it:
then its recorded training time is used), the first iteration (controllers' samples, two S-steps),
a frozen-conv iteration and a full-training iteration of the config, and estimates the schedule
as setup + first + (frozen_conv_iterations - 1) x frozen + (iterations - frozen_conv_iterations) x full.

``--workers 1,2`` measures the iterations once per worker count (:mod:`wgps.workers`; the same
samples and numbers each time) and reports each phase's speed-up over one worker: ``workers`` is the
wall time of the jobs (sampling, grasps and linearisation on every worker); ``sample``, ``grasp`` and
``dynamics`` add up the jobs' own times, so on several workers they exceed the wall time. The first
iteration with Ray includes starting it and building the actors' Worlds.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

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


def measure(config: str, overrides: list[str], workers: int = 1) -> dict:
    import torch

    from wgps.config import WorldConfig, load_config
    from wgps.mdgps import MDGPSAlgorithm
    from wgps.policy.vision import pretrained_vision
    from wgps.workers import Pool

    torch.set_num_threads(2)
    cfg = load_config(WorldConfig, config, overrides)
    t0 = time.perf_counter()
    vision, metrics, seconds = pretrained_vision(cfg)
    vision_s = seconds["dataset"] + (seconds["vision"] or metrics.get("train_seconds", 0.0))
    t1 = time.perf_counter()
    pool = Pool(cfg, workers)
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


def main() -> int:
    from wgps.config import split_cli_overrides

    argv, overrides = split_cli_overrides(sys.argv[1:])
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default="configs/mdgps_cylinder.toml")
    p.add_argument("--run", type=Path, default=None, help="summarise a finished run instead of measuring")
    p.add_argument("--workers", default="1", help="worker counts to measure, e.g. 1,2 (default 1)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    counts = [int(c) for c in args.workers.split(",") if c.strip()]
    if not args.run and len(counts) > 1:
        return _compare(args.config, overrides, counts, args.json)
    out = from_run(args.run) if args.run else measure(args.config, overrides, counts[0])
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


def _compare(config: str, overrides: list[str], counts: list[int], as_json: bool) -> int:
    """Each worker count measured in turn (the same iterations and numbers), and the speed-ups over the first."""
    runs = {n: measure(config, overrides, n) for n in counts}
    base = runs[counts[0]]["per_iteration_s"]
    speedup = {
        n: {kind: {p: base[kind][p] / r["per_iteration_s"][kind][p] for p in ("t_workers", "t_total")} for kind in base}
        for n, r in runs.items()
    }
    if as_json:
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


if __name__ == "__main__":
    from wgps.errors import cli_main

    sys.exit(cli_main(main)())
