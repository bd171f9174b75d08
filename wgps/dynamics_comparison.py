"""Analytic against fitted dynamics in trajectory optimisation alone (``wgps compare-dynamics trajopt``).

A :class:`Cell` is one training of :class:`~wgps.algorithm.TrajOptAlgorithm` (the C-step alone, no
policy) on one object: a dynamics kind, the samples drawn per condition and iteration, a seed, and its
placements: ``fixed``, the config's ``scene.conditions``; ``random``, as many drawn afresh at every
iteration within ``algorithm.placement_spread`` from the seed's training stream. Only the dynamics
kind differs between the cells of one object, sample count, seed and placements: the same conditions,
the same action noise.

:func:`run_cell` trains a cell and returns, per iteration, what the algorithm sees (the samples' grasp
success, their final eef distance, the samples drawn so far) and the wall time of each phase, then a
noise-free rollout of each final controller from its condition. :func:`run_cells` runs the cells a
cache does not hold on a :class:`~wgps.workers.Pool`, one cell per worker at a time, each stored as it
ends, so a killed comparison resumes; :func:`write_report` writes its tables and plots.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wgps.config import WorldConfig, with_object
from wgps.evaluate.cache import CellCache, run_key
from wgps.evaluate.reports import newcombe, wilson
from wgps.files import atomic_output, atomic_write

#: The dynamics kinds compared, in the tables' order.
KINDS = ("analytic", "fitted", "analytic+fitted")
#: The wall-time phases of an iteration (``IterationStats`` fields): what each costs.
PHASES = {
    "t_sample": "sampling",
    "t_grasp": "grasp routine",
    "t_dynamics": "linearisation (and cost expansion)",
    "t_trajopt": "C-step",
}


def pd_samples(cfg: WorldConfig, n: int, T: int, seed: int, lower: float = 0.0):
    """(samples, seconds, world): n trajectories of T steps of a noisy joint-space PD controller towards
    the grasping posture of condition 0, lowered by ``lower`` [m] (``wgps compare-dynamics prediction``
    and ``linearisation``), in one World of n worlds."""
    # deferred: the simulator (Warp) loads only when a comparison runs
    from wgps.controller import LinearGaussianController
    from wgps.ik import solve_tool_ik
    from wgps.sampling import sample
    from wgps.world import DX, World

    world = World(cfg, num_worlds=n)
    cond = np.zeros((n, 3)) + np.asarray(cfg.scene.conditions[0])
    world.reset(cond)
    target = world.grasps[0].tool_pose.copy()
    target[2, 3] -= lower
    q_star = solve_tool_ik(world, target[None])[0]
    # Gains from the arm's inertia at the start: a 3 rad/s, critically damped joint-space PD.
    inertia = np.diag(world.mass_matrix()[0])
    omega = 3.0
    ctrl = LinearGaussianController.joint_pd(T, DX, q_star, inertia * omega**2, 2.0 * omega * inertia, noise_std=1.0)
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    samples = sample(world, ctrl, cond, np.zeros(n, dtype=int), rng, progress=True)
    return samples, time.perf_counter() - t0, world


@dataclass(frozen=True)
class Cell:
    """One trajectory-optimisation run of the comparison."""

    object: str
    """A catalogue name or a mesh/USD path."""
    kind: str
    """``dynamics.kind``: analytic, fitted or analytic+fitted."""
    samples: int
    """Samples per condition and iteration (``algorithm.samples_per_condition``)."""
    seed: int
    """The run's seed (its action noise and, with random placements, its placements)."""
    placements: str
    """``fixed`` (the config's ``scene.conditions``) or ``random`` (drawn afresh every iteration)."""

    def label(self) -> str:
        where = f"{self.placements} placements"
        return f"{Path(self.object).stem}, {self.kind}, {self.samples} per condition, {where}, seed {self.seed}"

    def config(self, base: WorldConfig) -> WorldConfig:
        """``base`` with this cell's object, dynamics kind, samples, seed and placements."""
        a = dataclasses.replace(
            base.algorithm,
            mode="trajopt",
            objects=[],
            samples_per_condition=self.samples,
            sample_split="per_object",
            placements=self.placements,
            conditions_per_object=len(base.scene.conditions),
            objects_per_iteration=0,
        )
        d = dataclasses.replace(base.dynamics, kind=self.kind)
        return dataclasses.replace(with_object(base, self.object), seed=self.seed, algorithm=a, dynamics=d)


def run_cell(cfg: WorldConfig) -> dict:
    """Train ``cfg`` (a cell's :meth:`Cell.config`) for its ``algorithm.iterations``: per iteration its
    figures (``IterationStats`` fields), then ``final``: each condition's noise-free rollout of its
    last controller (success, final eef distance [m])."""
    # deferred: the algorithm (Warp, Newton) loads on the worker that runs the cell
    from wgps.algorithm import TrajOptAlgorithm
    from wgps.rollout import final_eef_distance

    algo = TrajOptAlgorithm(cfg)
    rows = [dataclasses.asdict(algo.iteration(itr)) for itr in range(cfg.algorithm.iterations)]
    trials = next(iter(algo.draw_samples(None, noisy=False).values()))
    # Noise-free, a condition's N rollouts are one: keep the first of each.
    first = np.unique(trials.samples.condition, return_index=True)[1]
    eef = final_eef_distance(trials.samples.x)
    final = [
        {"success": bool(trials.success[w]), "final_eef_m": float(eef[w]), "placement": algo.conditions[c].placement}
        for c, w in zip(trials.samples.condition[first], first)
    ]
    return {"iterations": rows, "final": final}


def run_cells(
    base: WorldConfig,
    cells: list[Cell],
    cache: CellCache,
    pool,
    on_done: Callable[[Cell, bool], None] = lambda cell, reused: None,
) -> dict[Cell, dict]:
    """Each cell's :func:`run_cell` outcome: from ``cache`` where it holds the cell (same config, stage,
    object, code and libraries), else run on ``pool`` and stored as soon as it ends."""
    configs = {cell: cell.config(base) for cell in cells}
    keys = {cell: run_key(configs[cell], comparison="trajopt") for cell in cells}
    out = {}
    for cell in cells:
        outcome = cache.get(keys[cell])
        if outcome is not None:
            out[cell] = outcome
            on_done(cell, True)
    todo = [cell for cell in cells if cell not in out]
    for i, outcome in pool.map(run_cell, [configs[c] for c in todo], [c.label() for c in todo]):
        cell = todo[i]
        cache.put(keys[cell], dataclasses.asdict(cell), outcome)
        out[cell] = outcome
        on_done(cell, False)
    return {cell: out[cell] for cell in cells}


# -- reports -------------------------------------------------------------------------------------------


def iteration_rows(outcomes: dict[Cell, dict]) -> list[dict]:
    """One row per cell and iteration: the cell, the iteration's figures, the samples drawn per condition
    so far and the cumulative wall time of each phase [s]."""
    rows = []
    for cell, outcome in outcomes.items():
        total = dict.fromkeys([*PHASES, "t_total"], 0.0)
        for r in outcome["iterations"]:
            for k in total:
                total[k] += r[k]
            rows.append(
                {
                    **dataclasses.asdict(cell),
                    "iteration": r["iteration"],
                    "samples_per_condition_drawn": cell.samples * (r["iteration"] + 1),
                    "grasp_success": r["grasp_success"],
                    "final_eef_distance_m": r["final_eef_distance_m"],
                    "mean_cost": r["mean_cost"],
                    "cstep_kept": r["cstep_kept"],
                    **{f"cum_{k}": v for k, v in total.items()},
                }
            )
    return rows


def _group(outcomes: dict[Cell, dict]) -> dict[tuple, dict[Cell, dict]]:
    """Cells by (object, placements, kind, samples), their seeds inside."""
    groups: dict[tuple, dict[Cell, dict]] = {}
    for cell, outcome in outcomes.items():
        groups.setdefault((cell.object, cell.placements, cell.kind, cell.samples), {})[cell] = outcome
    return groups


def time_to_target(outcome: dict, target: float) -> float:
    """Wall time [s] until the first iteration whose samples' grasp success reaches ``target`` (inf: never)."""
    total = 0.0
    for r in outcome["iterations"]:
        total += r["t_total"]
        if r["grasp_success"] >= target - 1e-9:
            return total
    return math.inf


def summary_rows(outcomes: dict[Cell, dict], target: float) -> list[dict]:
    """One row per (object, placements, kind, samples) over its seeds: the last iteration's samples and the
    final noise-free rollouts (successes, trials), the mean final eef distance, the mean wall time per
    phase over the run [s], and the median time to ``target`` success [s]."""
    rows = []
    for (obj, placements, kind, samples), group in _group(outcomes).items():
        k_last, n_last = (sum(c) for c in zip(*(_last_counts(o, samples) for o in group.values())))
        final = [f for o in group.values() for f in o["final"]]
        times = sorted(time_to_target(o, target) for o in group.values())
        iterations = len(next(iter(group.values()))["iterations"])
        row = {
            "object": obj,
            "placements": placements,
            "kind": kind,
            "samples": samples,
            "seeds": len(group),
            "iterations": iterations,
            "last_successes": k_last,
            "last_trials": n_last,
            "final_successes": sum(f["success"] for f in final),
            "final_trials": len(final),
            "final_eef_cm": 100 * float(np.mean([f["final_eef_m"] for f in final])),
            "samples_drawn_per_condition": samples * iterations,
            "median_time_to_target_s": float(np.median(times)),
        }
        for phase in [*PHASES, "t_total"]:
            row[f"{phase}_s"] = float(np.mean([sum(r[phase] for r in o["iterations"]) for o in group.values()]))
        rows.append(row)
    order = {k: i for i, k in enumerate(KINDS)}
    rows.sort(key=lambda r: (r["object"], r["placements"], order.get(r["kind"], 99), r["samples"]))
    return rows


def _rate(k: int, n: int) -> str:
    lo, hi = wilson(k, n)
    return f"{k}/{n}, {k / n:.0%} [{lo:.0%}, {hi:.0%}]" if n else "-"


def paired_difference(outcomes: dict[Cell, dict], cell: Cell, reference: str, draws: int = 2000) -> tuple:
    """The final noise-free success of ``cell``'s group minus that of kind ``reference`` at the same
    object, placements and samples, paired by seed and condition: (difference, 95% bootstrap interval
    low, high, pairs); NaNs where the reference was not run."""
    mine, ref = {}, {}
    for c, o in outcomes.items():
        same = (c.object, c.placements, c.samples) == (cell.object, cell.placements, cell.samples)
        if same and c.kind in (cell.kind, reference):
            for j, f in enumerate(o["final"]):
                (mine if c.kind == cell.kind else ref)[(c.seed, j)] = float(f["success"])
    pairs = sorted(set(mine) & set(ref))
    if not pairs:
        return (math.nan, math.nan, math.nan, 0)
    d = np.array([mine[p] - ref[p] for p in pairs])
    rng = np.random.default_rng(0)  # the interval is a summary of fixed data: the same every time
    boot = d[rng.integers(0, len(d), (draws, len(d)))].mean(axis=1)
    return (float(d.mean()), float(np.quantile(boot, 0.025)), float(np.quantile(boot, 0.975)), len(pairs))


def _last_counts(outcome: dict, samples: int) -> tuple[int, int]:
    """(successes, trials) of a run's last iteration's samples: ``samples`` per condition."""
    n = samples * len(outcome["final"])
    return round(outcome["iterations"][-1]["grasp_success"] * n), n


def sample_difference(outcomes: dict[Cell, dict], cell: Cell, reference: str) -> tuple:
    """The last iteration's sample success of ``cell``'s group minus that of kind ``reference`` at the same
    object, placements and samples, each pooled over its seeds: (difference, 95% Newcombe interval low,
    high); NaNs where the reference was not run."""
    counts = {cell.kind: [0, 0], reference: [0, 0]}
    for c, o in outcomes.items():
        if (c.object, c.placements, c.samples) == (cell.object, cell.placements, cell.samples) and c.kind in counts:
            k, n = _last_counts(o, c.samples)
            counts[c.kind][0] += k
            counts[c.kind][1] += n
    (k1, n1), (k2, n2) = counts[cell.kind], counts[reference]
    return newcombe(k1, n1, k2, n2) if n1 and n2 else (math.nan, math.nan, math.nan)


def matching_samples(outcomes: dict[Cell, dict], obj: str, placements: str, kind: str) -> tuple[int | None, str]:
    """The fewest samples per condition from which on (there and at every larger count run) ``kind`` is not
    shown below analytic at the same samples, neither on the last iteration's samples
    (:func:`sample_difference`) nor on the final noise-free rollouts (:func:`paired_difference`): both 95%
    intervals reach 0. Returns it (None: not at the largest count) and the words saying so."""
    cells = sorted(
        {c.samples: c for c in outcomes if (c.object, c.placements, c.kind) == (obj, placements, kind)}.items()
    )
    found, words = None, f"not within {cells[-1][0] if cells else 0} per condition"
    for samples, cell in reversed(cells):  # from the most samples down: a match must hold at every larger count
        diff, lo, hi, n = paired_difference(outcomes, cell, "analytic")
        s_diff, s_lo, s_hi = sample_difference(outcomes, cell, "analytic")
        if not (n and hi >= 0 and s_hi >= 0):
            break
        found, words = (
            samples,
            (
                f"{samples} per condition and more (at {samples}: the last iteration's samples {s_diff:+.0%} "
                f"[{s_lo:+.0%}, {s_hi:+.0%}]; the final rollouts {diff:+.0%} [{lo:+.0%}, {hi:+.0%}], {n} pairs)"
            ),
        )
    return found, words


def write_report(outcomes: dict[Cell, dict], out: Path, target: float, command: str) -> str:
    """iterations.csv, summary.csv, compare_trajopt.md and one plot per object and placements
    (``trajopt_<object>_<placements>.png``); returns the Markdown."""
    rows = iteration_rows(outcomes)
    write_csv(out / "iterations.csv", rows)
    summary = summary_rows(outcomes, target)
    write_csv(out / "summary.csv", summary)
    lines = [
        "# Trajectory optimisation alone: analytic against fitted dynamics",
        "",
        f"`{command}`",
        "",
        "Per object, placements, dynamics kind and samples per condition, over the seeds: the samples' grasp",
        "success at the last iteration, a noise-free rollout of each final controller from its condition,",
        "the final eef distance of those rollouts, and the mean wall time per run of each phase [s] (every",
        f"worker one core). Time to {target:.0%}: the median over seeds of the run's wall time until its samples",
        "first reach that success (inf: never). 95% Wilson intervals. A kind matches analytic from the fewest",
        "samples per condition from which on it is shown below analytic neither on the last iteration's samples",
        "(Newcombe's interval of the difference, pooled over seeds) nor on the final rollouts (bootstrap,",
        "paired by seed and condition).",
        "",
    ]
    for (obj, placements), group in _by_task(summary).items():
        lines += [
            f"## {Path(obj).stem}, {placements} placements",
            "",
            "| dynamics | samples | seeds | last iteration's samples | final, noise-free | final eef [cm] | "
            + " | ".join(PHASES.values())
            + f" | total [s] | time to {target:.0%} [s] |",
            "|---" * (8 + len(PHASES)) + "|",
        ]
        for r in group:
            times = " | ".join(f"{r[f'{p}_s']:.0f}" for p in PHASES)
            lines.append(
                f"| {r['kind']} | {r['samples']} | {r['seeds']} | {_rate(r['last_successes'], r['last_trials'])} | "
                f"{_rate(r['final_successes'], r['final_trials'])} | {r['final_eef_cm']:.1f} | {times} | "
                f"{r['t_total_s']:.0f} | {r['median_time_to_target_s']:.0f} |"
            )
        lines.append("")
        for kind in KINDS[1:]:
            if any(r["kind"] == kind for r in group):
                lines.append(f"- {kind} matches analytic at: {matching_samples(outcomes, obj, placements, kind)[1]}.")
        ratio = _time_ratio(group)
        if ratio:
            lines.append(f"- {ratio}")
        lines.append("")
        _plot(outcomes, obj, placements, out / f"trajopt_{Path(obj).stem}_{placements}.png")
    text = "\n".join(lines)
    atomic_write(out / "compare_trajopt.md", text)
    return text


def _by_task(summary: list[dict]) -> dict[tuple, list[dict]]:
    out: dict[tuple, list[dict]] = {}
    for r in summary:
        out.setdefault((r["object"], r["placements"]), []).append(r)
    return out


def _time_ratio(group: list[dict]) -> str:
    """The fastest sample count of each kind to the target success, and fitted's time over analytic's."""
    best = {}
    for r in group:
        t = r["median_time_to_target_s"]
        if math.isfinite(t) and (r["kind"] not in best or t < best[r["kind"]][0]):
            best[r["kind"]] = (t, r["samples"])
    if "analytic" not in best:
        return ""
    t_a, n_a = best["analytic"]
    words = [f"fastest to the target: analytic {t_a:.0f} s ({n_a} per condition)"]
    for kind in KINDS[1:]:
        if kind in best:
            t, n = best[kind]
            words.append(f"{kind} {t:.0f} s ({n} per condition, {t / t_a:.2f}x analytic's)")
        elif any(r["kind"] == kind for r in group):
            words.append(f"{kind} never")
    return "; ".join(words) + "."


def write_csv(path: Path, rows: list[dict]) -> None:
    """``rows`` as a CSV file with their first row's keys as columns, written atomically."""
    with atomic_output(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else [])
        w.writeheader()
        w.writerows(rows)


def _plot(outcomes: dict[Cell, dict], obj: str, placements: str, path: Path) -> None:
    """Success of the samples against samples drawn per condition and against wall time: a line per
    kind and sample count (the mean over seeds), a colour per kind."""
    import matplotlib  # deferred: matplotlib (1 s with pyplot) loads only to draw

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred: as above

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    colours = dict(zip(KINDS, ("tab:blue", "tab:orange", "tab:green")))
    groups = {k: v for k, v in _group(outcomes).items() if k[:2] == (obj, placements)}
    counts = sorted({k[3] for k in groups})
    for (_, _, kind, samples), group in sorted(groups.items(), key=lambda kv: (kv[0][2], kv[0][3])):
        runs = list(group.values())
        success = np.mean([[r["grasp_success"] for r in o["iterations"]] for o in runs], axis=0)
        seconds = np.mean([np.cumsum([r["t_total"] for r in o["iterations"]]) for o in runs], axis=0)
        drawn = samples * np.arange(1, len(success) + 1)
        alpha = 0.35 + 0.65 * (counts.index(samples) + 1) / len(counts)
        label = f"{kind}, {samples}"
        axes[0].plot(drawn, success, "o-", ms=3, color=colours.get(kind), alpha=alpha, label=label)
        axes[1].plot(seconds, success, "o-", ms=3, color=colours.get(kind), alpha=alpha, label=label)
    axes[0].set_xlabel("samples drawn per condition")
    axes[1].set_xlabel("wall time [s] (mean over seeds)")
    axes[0].set_ylabel("grasp success of the samples")
    for ax in axes:
        ax.set_xscale("log")
        ax.grid(True, alpha=0.3)
    axes[1].legend(fontsize=7, ncol=2, title="dynamics, samples per condition", title_fontsize=7)
    fig.suptitle(f"trajectory optimisation alone: {Path(obj).stem}, {placements} placements")
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
