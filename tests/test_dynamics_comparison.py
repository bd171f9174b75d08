"""``wgps compare-dynamics trajopt`` (:mod:`wgps.dynamics_comparison`): its cells' configs, the figures made
from their outcomes, and (slow) the command itself: it resumes a killed comparison and gives the same
cells on two Ray workers, one of them killed mid-cell, as on one."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import subprocess
import sys

import pytest

from wgps.config import PROJECT_ROOT, WorldConfig, load_config, to_dict
from wgps.dynamics_comparison import (
    Cell,
    matching_samples,
    paired_difference,
    sample_difference,
    summary_rows,
    time_to_target,
    write_report,
)


def _outcome(successes: list[float], final: list[bool], seconds: float = 10.0) -> dict:
    """A cell's outcome as run_cell returns it: an iteration per entry of ``successes``, a final rollout per
    entry of ``final``."""
    iterations = [
        {
            "iteration": i,
            "grasp_success": s,
            "final_eef_distance_m": 0.1 / (i + 1),
            "mean_cost": 1.0,
            "cstep_kept": 0,
            "t_sample": seconds / 2,
            "t_grasp": 1.0,
            "t_dynamics": seconds / 4,
            "t_trajopt": 0.5,
            "t_total": seconds,
        }
        for i, s in enumerate(successes)
    ]
    final_rows = [{"success": f, "final_eef_m": 0.01, "placement": [0, 0, 0]} for f in final]
    return {"iterations": iterations, "final": final_rows}


def test_a_cells_config_differs_from_its_other_kinds_only_in_the_dynamics_kind():
    base = load_config(WorldConfig, "configs/trajopt_cylinder.toml")
    a = Cell("nut", "analytic", 3, 2, "random").config(base)
    f = Cell("nut", "fitted", 3, 2, "random").config(base)
    assert (a.scene.object, a.seed, a.algorithm.samples_per_condition) == ("nut", 2, 3)
    assert a.algorithm.mode == "trajopt" and a.algorithm.placements == "random"
    assert a.algorithm.conditions_per_object == len(base.scene.conditions)
    assert (a.dynamics.kind, f.dynamics.kind) == ("analytic", "fitted")
    assert dataclasses.replace(f, dynamics=a.dynamics) == a


def test_time_to_target_is_the_wall_time_until_the_samples_first_reach_it():
    assert time_to_target(_outcome([0.0, 0.5, 0.8, 0.6], [True], seconds=10.0), 0.75) == 30.0
    assert time_to_target(_outcome([0.0, 0.5], [True]), 0.75) == math.inf


def test_the_paired_difference_pairs_seed_and_condition_and_matching_takes_the_fewest_samples():
    outcomes = {}
    for seed in range(3):
        outcomes[Cell("cylinder", "analytic", 2, seed, "fixed")] = _outcome([1.0], [True] * 4)
        outcomes[Cell("cylinder", "analytic", 5, seed, "fixed")] = _outcome([1.0], [True] * 4)
        outcomes[Cell("cylinder", "fitted", 2, seed, "fixed")] = _outcome([0.0], [False] * 4)
        outcomes[Cell("cylinder", "fitted", 5, seed, "fixed")] = _outcome([1.0], [True, True, True, seed != 0])
    diff, lo, hi, n = paired_difference(outcomes, Cell("cylinder", "fitted", 2, 0, "fixed"), "analytic")
    assert (diff, lo, hi, n) == (-1.0, -1.0, -1.0, 12)
    diff, lo, hi, n = paired_difference(outcomes, Cell("cylinder", "fitted", 5, 0, "fixed"), "analytic")
    assert n == 12 and diff == pytest.approx(-1 / 12) and lo < diff and hi == 0.0
    assert matching_samples(outcomes, "cylinder", "fixed", "fitted")[0] == 5
    # Level on the final rollouts but below on the last iteration's 24 samples (12 of 24 against 24 of 24):
    # not a match.
    for seed in range(3):
        outcomes[Cell("cylinder", "analytic", 3, seed, "fixed")] = _outcome([1.0], [True] * 4)
        outcomes[Cell("cylinder", "fitted", 3, seed, "fixed")] = _outcome([0.5], [True] * 4)
    diff, lo, hi = sample_difference(outcomes, Cell("cylinder", "fitted", 3, 0, "fixed"), "analytic")
    assert diff == -0.5 and lo < diff < hi < 0
    assert paired_difference(outcomes, Cell("cylinder", "fitted", 3, 0, "fixed"), "analytic")[:3] == (0, 0, 0)
    assert matching_samples(outcomes, "cylinder", "fixed", "fitted")[0] == 5
    # A match must hold at every larger count: below again at 10, fitted matches from no count run.
    for seed in range(3):
        outcomes[Cell("cylinder", "analytic", 10, seed, "fixed")] = _outcome([1.0], [True] * 4)
        outcomes[Cell("cylinder", "fitted", 10, seed, "fixed")] = _outcome([0.0], [False] * 4)
    assert matching_samples(outcomes, "cylinder", "fixed", "fitted") == (None, "not within 10 per condition")
    outcomes = {c: o for c, o in outcomes.items() if c.samples != 10}
    # Without the 5-sample cells fitted never matches within what was run.
    two = {c: o for c, o in outcomes.items() if c.samples == 2}
    samples, words = matching_samples(two, "cylinder", "fixed", "fitted")
    assert samples is None and words == "not within 2 per condition"


def test_newcombes_interval_holds_the_difference_and_is_wider_for_fewer_trials():
    from wgps.evaluate.reports import newcombe

    d, lo, hi = newcombe(16, 20, 20, 20)
    assert d == pytest.approx(-0.2) and lo < -0.2 < hi
    d4, lo4, hi4 = newcombe(64, 80, 80, 80)
    assert d4 == pytest.approx(-0.2) and lo < lo4 and hi4 < hi < 0.01
    assert newcombe(5, 10, 5, 10)[0] == 0 and newcombe(5, 10, 5, 10)[1] == -newcombe(5, 10, 5, 10)[2]


def test_the_summary_counts_each_groups_trials_over_its_seeds():
    outcomes = {
        Cell("cylinder", "analytic", 3, seed, "fixed"): _outcome([0.0, 2 / 3], [True, seed == 0]) for seed in (0, 1)
    }
    (row,) = summary_rows(outcomes, target=0.5)
    # The last iteration: 2/3 of 3 samples x 2 conditions per seed; final: 3 of 4 rollouts.
    assert (row["last_successes"], row["last_trials"]) == (8, 12)
    assert (row["final_successes"], row["final_trials"]) == (3, 4)
    assert row["seeds"] == 2 and row["samples_drawn_per_condition"] == 6
    assert row["t_total_s"] == 20.0 and row["median_time_to_target_s"] == 20.0


def test_the_report_writes_its_tables_and_a_plot_per_task(tmp_path):
    outcomes = {
        Cell(o, k, n, 0, p): _outcome([0.0, 1.0], [True])
        for o in ("cylinder", "nut")
        for p in ("fixed", "random")
        for k in ("analytic", "fitted")
        for n in (2, 5)
    }
    text = write_report(outcomes, tmp_path, 0.75, "wgps compare-dynamics trajopt")
    assert text.count("\n## ") == 4 and "fitted matches analytic at: 2 per condition" in text
    assert len(list(csv.DictReader(open(tmp_path / "iterations.csv")))) == 16 * 2
    assert len(list(csv.DictReader(open(tmp_path / "summary.csv")))) == 16
    for o in ("cylinder", "nut"):
        for p in ("fixed", "random"):
            assert (tmp_path / f"trajopt_{o}_{p}.png").stat().st_size > 1000


# -- the command -------------------------------------------------------------------------------------------

SMOKE = ["compare-dynamics", "trajopt", "--smoke"]


def _run(out, *extra, env=None):
    return subprocess.run(
        [sys.executable, "-m", "wgps", *SMOKE, "--out", str(out), *extra],
        cwd=PROJECT_ROOT,
        capture_output=True,
        text=True,
        timeout=900,
        env={**os.environ, "OMP_NUM_THREADS": "1", **(env or {})},
    )


def _cells(out) -> list[dict]:
    """The cells a comparison kept, less their wall times (the one thing that differs between runs)."""
    cells = json.loads((out / "cells.json").read_text())
    for c in cells.values():
        for r in c["run"]["iterations"]:
            for k in [k for k in r if k.startswith("t_")]:
                del r[k]
    return sorted(cells.items())


@pytest.mark.slow
def test_a_killed_comparison_resumes_and_gives_the_cells_of_one_that_ran_through(tmp_path):
    whole = _run(tmp_path / "whole", "--workers", "1")
    assert whole.returncode == 0, whole.stderr[-3000:]
    assert "2 cells run, 0 from" in whole.stdout
    # The process dies as the second cell starts (the first cell's Worker.call, its two jobs, then this one).
    killed = _run(tmp_path / "killed", "--workers", "1", env={"WGPS_KILL_AT": "job:4"})
    assert killed.returncode == -9
    assert len(json.loads((tmp_path / "killed" / "cells.json").read_text())) == 1
    resumed = _run(tmp_path / "killed", "--workers", "1")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "1 cells run, 1 from" in resumed.stdout
    assert _cells(tmp_path / "killed") == _cells(tmp_path / "whole")
    # Run again, every cell comes from the cache and the report is unchanged.
    again = _run(tmp_path / "whole", "--workers", "1")
    assert "0 cells run, 2 from" in again.stdout
    rows = list(csv.DictReader(open(tmp_path / "whole" / "summary.csv")))
    assert [r["kind"] for r in rows] == ["analytic", "fitted"]
    assert all(math.isfinite(float(r["t_total_s"])) for r in rows)


@pytest.mark.slow
def test_two_workers_one_killed_mid_cell_give_the_cells_of_one(tmp_path):
    one = _run(tmp_path / "one", "--workers", "1")
    assert one.returncode == 0, one.stderr[-3000:]
    once = tmp_path / "killed_once"
    two = _run(tmp_path / "two", "--workers", "2", env={"WGPS_KILL_AT": "sample:30", "WGPS_KILL_ONCE": str(once)})
    assert two.returncode == 0, two.stderr[-3000:]
    assert once.exists()  # an actor did die, and Ray ran its cell again
    assert _cells(tmp_path / "two") == _cells(tmp_path / "one")


def test_the_configs_whole_content_keys_a_cell():
    """A changed key anywhere in the config (not only the world's sections) is another cell."""
    from wgps.evaluate.cache import run_key

    base = Cell("cylinder", "analytic", 3, 0, "fixed").config(load_config(WorldConfig, "configs/trajopt_cylinder.toml"))
    other = dataclasses.replace(base, trajopt=dataclasses.replace(base.trajopt, kl_step=0.3))
    assert to_dict(other) != to_dict(base)
    assert run_key(other) != run_key(base) and run_key(base) == run_key(base)
    assert run_key(base, comparison="trajopt") != run_key(base)
