"""The training command on a tiny config: run folder contents, refusal of another config's folder, resume."""

from __future__ import annotations

import json
import subprocess
import sys

from wgps.config import PROJECT_ROOT

TINY = [
    "--sim.horizon", "10",
    "--scene.conditions", "[[0.0, 0.0, 0.0]]",
    "--algorithm.iterations", "1",
    "--algorithm.samples_per_condition", "2",
    "--grasp.close_steps", "2", "--grasp.return_steps", "2", "--grasp.hold_steps", "1",
]


def run(*args):
    return subprocess.run([sys.executable, "-m", "wgps.train", *args], cwd=PROJECT_ROOT, capture_output=True, text=True)


def test_train_smoke_and_run_folder(tmp_path):
    out = tmp_path / "run"
    r = run("--out", str(out), *TINY)
    assert r.returncode == 0, r.stderr[-2000:]
    for name in ("metrics.csv", "metrics.png", "checkpoint.pkl", "result.json", "config.toml"):
        assert (out / name).is_file(), name
    result = json.loads((out / "result.json").read_text())
    assert 0.0 <= result["final_rollouts"]["grasp_success"] <= 1.0
    assert "final controllers" in r.stdout
    again = run("--out", str(out), *TINY)  # same config, no --resume
    assert again.returncode == 2 and "pass --resume" in again.stderr
    other = run("--out", str(out), *TINY, "--cost.w_u", "0.5")
    assert other.returncode == 2 and "another config" in other.stderr and "Traceback" not in other.stderr


def test_bad_config_key_is_one_line(tmp_path):
    r = run("--out", str(tmp_path / "x"), "--trajopt.kl_stepp", "0.1")
    assert r.returncode == 2
    assert "unknown config key trajopt.'kl_stepp' (did you mean 'kl_step'?)" in r.stderr and "Traceback" not in r.stderr


def test_resume_continues_where_it_stopped(tmp_path):
    """Two iterations in one go equal one iteration, then a resumed second (same seed)."""
    import csv

    two = TINY[:]
    two[two.index("--algorithm.iterations") + 1] = "2"
    full, split = tmp_path / "full", tmp_path / "split"
    assert run("--out", str(full), *two).returncode == 0
    first = run("--out", str(split), *two, "--stop-after", "1")  # as if killed after iteration 0
    assert first.returncode == 0, first.stderr[-2000:]
    resumed = run("--out", str(split), *two, "--resume")
    assert resumed.returncode == 0 and "resuming" in resumed.stdout

    def rows(path):
        with open(path / "metrics.csv") as f:
            return [(r["mean_cost"], r["final_eef_distance_m"], r["kl"]) for r in csv.DictReader(f)]

    assert rows(full) == rows(split)
