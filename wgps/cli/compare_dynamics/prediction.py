"""Held-out prediction errors of analytic (tape, fd), fitted (GPS) and analytic+fitted dynamics.

    wgps compare-dynamics prediction [--config configs/world.toml] [--samples 20] [--test 5] [--quick]
                                     [--smoke] [--json] [--out runs/compare_dynamics/prediction]
                                     [--section.key VALUE ...]

Draws trajectories from a noisy joint-space PD controller (towards the grasping posture of
condition 0) in batched worlds, holds out ``--test`` of them, and fits every mode on the first
N = 2, 5, 10, ... ``--samples`` of the rest. Per mode and N it reports:

- one-step error: RMS of (predicted - true) x_{t+1} on the held-out trajectories, divided by the
  RMS of (x_{t+1} - x_t) (so 1.0 is no better than predicting no change);
- k-step error: the same for an open-loop roll-out of the linear model from x_t for k steps with
  the recorded actions, divided by the RMS of (x_{t+k} - x_t);
- wall time of the fit and the sample trajectories it consumed (the analytic modes also simulate
  extra steps internally: T - 1 worlds for the tape, 22 (T - 1) for finite differences).

Writes ``compare_dynamics.md``, ``compare_dynamics.csv`` and ``compare_dynamics.png`` (error vs
samples used) to ``--out``; ``--json`` prints one JSON object with the figures. ``--quick``: T = 30, up
to 8 training trajectories (under a minute); ``--smoke``: T = 12, 4 of them (the fitted prior's 40
transitions) and 1 held out, every error checked finite.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

import wgps
from wgps.config import WorldConfig, load_config
from wgps.dynamics_comparison import pd_samples, write_csv
from wgps.files import atomic_output, atomic_write, writable_folder
from wgps.scene.feasibility import check_task

SHARED = {"config": "configs/world.toml", "out": Path("runs/compare_dynamics/prediction"), "smoke": False}
OVERRIDES = True

MODES = ("analytic", "analytic-fd", "fitted", "analytic+fitted")


def one_step_error(dyn, test) -> float:
    x, u = test.x, test.u
    pred = np.einsum("tij,ntj->nti", dyn.Fm[:-1], np.concatenate([x[:, :-1], u[:, :-1]], axis=-1)) + dyn.fv[None, :-1]
    return float(np.sqrt(np.mean((pred - x[:, 1:]) ** 2)) / np.sqrt(np.mean((x[:, 1:] - x[:, :-1]) ** 2)))


def k_step_error(dyn, test, k: int) -> float:
    x, u = test.x, test.u
    T = x.shape[1]
    errs, base = [], []
    for t0 in range(0, T - k, max(1, k // 2)):
        xp = x[:, t0]
        for t in range(t0, t0 + k):
            xp = np.concatenate([xp, u[:, t]], axis=-1) @ dyn.Fm[t].T + dyn.fv[t]
        errs.append(np.mean((xp - x[:, t0 + k]) ** 2))
        base.append(np.mean((x[:, t0 + k] - x[:, t0]) ** 2))
    return float(np.sqrt(np.mean(errs)) / np.sqrt(np.mean(base)))


def make_mode(mode: str, cfg, world, T: int):
    if mode == "analytic-fd":
        cfg = dataclasses.replace(cfg, dynamics=dataclasses.replace(cfg.dynamics, kind="analytic", analytic_mode="fd"))
    else:
        cfg = dataclasses.replace(cfg, dynamics=dataclasses.replace(cfg.dynamics, kind=mode, analytic_mode="tape"))
    return wgps.make_dynamics(cfg, world, T)


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib  # deferred: matplotlib (1 s with pyplot) loads only to draw

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred: as above

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for mode in MODES:
        r = [row for row in rows if row["mode"] == mode]
        if not r:
            continue
        n = [row["samples"] for row in r]
        axes[0].plot(n, [row["one_step_error"] for row in r], "o-", label=mode)
        axes[1].plot(n, [row["k_step_error"] for row in r], "o-", label=mode)
    axes[0].set_title("one-step prediction error (held out)")
    axes[1].set_title(f"open-loop {rows[0]['k']}-step error (held out)")
    for ax in axes:
        ax.set_xlabel("sample trajectories used")
        ax.set_ylabel("normalised RMS error")
        ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
    axes[0].legend()
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)


def add_arguments(p) -> None:
    p.add_argument("--samples", type=int, default=20, help="largest number of training trajectories")
    p.add_argument("--test", type=int, default=5, help="held-out trajectories")
    p.add_argument("--k", type=int, default=10, help="open-loop horizon of the k-step error")
    p.add_argument("--quick", action="store_true", help="T = 30, up to 8 training trajectories (under a minute)")
    p.add_argument("--modes", default=",".join(MODES))
    p.add_argument("--json", action="store_true")


def run(args) -> int:
    cfg = load_config(WorldConfig, args.config, args.overrides)
    writable_folder(args.out, "--out")  # before the rollouts
    check_task(cfg)  # the object at scene.conditions: on the table, reachable, in view, liftable
    T = 12 if args.smoke else 30 if args.quick else cfg.sim.horizon
    n_max = 4 if args.smoke else min(args.samples, 8) if args.quick else args.samples
    n_test = 1 if args.smoke else min(args.test, 3) if args.quick else args.test
    k = min(args.k, T // 2) if args.smoke else args.k
    counts = [n_max] if args.smoke else [n for n in (2, 5, 10, 20, 40) if n < n_max] + [n_max]
    modes = args.modes.split(",")
    log = sys.stderr if args.json else sys.stdout

    samples, t_sample, world = pd_samples(cfg, n_max + n_test, T, cfg.seed)
    train, test = samples.take(slice(0, n_max)), samples.take(slice(n_max, n_max + n_test))
    print(f"sampled {samples.N} trajectories of {T} steps in {t_sample:.1f} s", file=log)
    rows = []
    for mode in modes:
        dyn = make_mode(mode, cfg, world, T)
        for n in counts:
            if mode in ("analytic", "analytic-fd") and n != counts[0] and n != counts[-1]:
                continue  # the analytic fit barely depends on N: its mean and its noise estimate
            if mode.startswith("fitted"):
                dyn = make_mode(mode, cfg, world, T)  # a fresh buffer for each N
            t0 = time.perf_counter()
            fit = dyn.fit(train.take(slice(0, n)))
            seconds = time.perf_counter() - t0
            extra = {"analytic": T - 1, "analytic-fd": 22 * (T - 1), "analytic+fitted": T - 1}.get(mode, 0)
            row = {
                "mode": mode,
                "samples": n,
                "one_step_error": one_step_error(fit, test),
                "k_step_error": k_step_error(fit, test, k),
                "k": k,
                "fit_seconds": seconds,
                "extra_simulated_steps": extra,
            }
            rows.append(row)
            print(
                f"{mode:>16} N={n:<3} one-step {row['one_step_error']:.4f}  {k}-step "
                f"{row['k_step_error']:.4f}  fit {seconds:.2f} s",
                file=log,
                flush=True,
            )

    write_csv(args.out / "compare_dynamics.csv", rows)
    lines = [
        f"Held-out errors on {n_test} trajectories of T = {T} (normalised RMS; 1.0 = predicting no change).",
        "",
        f"| mode | trajectories | one-step error | {k}-step error | fit time [s] | extra simulated steps |",
        "|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['mode']} | {r['samples']} | {r['one_step_error']:.4f} | {r['k_step_error']:.4f} | "
        f"{r['fit_seconds']:.2f} | {r['extra_simulated_steps']} |"
        for r in rows
    ]
    atomic_write(args.out / "compare_dynamics.md", "\n".join(lines) + "\n")
    plot(rows, args.out / "compare_dynamics.png")
    if args.json:
        print(json.dumps({"T": T, "test_trajectories": n_test, "sampling_seconds": t_sample, "rows": rows}))
    else:
        print("\n".join(lines[2:]))
        print(f"\nwrote {args.out}/compare_dynamics.md, .csv, .png")
    if args.smoke and not all(math.isfinite(r[c]) for r in rows for c in ("one_step_error", "k_step_error")):
        print("smoke: an error is not finite", file=sys.stderr)
        return 1
    return 0
