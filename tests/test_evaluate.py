"""python -m wgps.evaluate on a tiny setup: the success table, robustness files, clear errors."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from wgps.config import PROJECT_ROOT
from wgps.evaluate.reports import wilson

TINY = ["--sim.horizon", "8", "--grasp.close_steps", "2", "--grasp.return_steps", "2", "--grasp.hold_steps", "1"]


def evaluate(*args):
    return subprocess.run(
        [sys.executable, "-m", "wgps.evaluate", *args], cwd=PROJECT_ROOT, capture_output=True, text=True
    )


def test_wilson_interval():
    lo, hi = wilson(8, 10)
    assert lo == pytest.approx(0.490, abs=1e-3) and hi == pytest.approx(0.943, abs=1e-3)
    assert wilson(0, 5)[0] == 0.0 and wilson(5, 5)[1] == 1.0


@pytest.fixture(scope="module")
def untrained_policy(tmp_path_factory):
    """A policy.pt as the training command writes it, with an untrained network."""
    import torch
    import trimesh

    from wgps.config import WorldConfig, load_config, to_dict
    from wgps.policy.networks import PolicyNet
    from wgps.policy.policy import GaussianPolicy, save_policy

    root = tmp_path_factory.mktemp("eval")
    cfg = load_config(WorldConfig, PROJECT_ROOT / "configs/mdgps_cylinder.toml")
    torch.manual_seed(0)
    policy = GaussianPolicy(PolicyNet(cfg.camera.height), var=np.ones(7))
    (root / "run").mkdir()
    save_policy(root / "run" / "policy.pt", policy, to_dict(cfg), "test")
    trimesh.creation.box(extents=(0.3, 0.3, 0.1)).export(root / "crate.stl")
    return root


def test_evaluate_writes_tables_and_reports_unholdable(untrained_policy):
    root = untrained_policy
    out = root / "out"
    r = evaluate(
        "--policy",
        str(root / "run"),
        "--objects",
        f"cylinder,{root / 'crate.stl'}",
        "--trials",
        "2",
        "--pose-error",
        "0,0.03",
        "--out",
        str(out),
        *TINY,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    for name in ("success.md", "success.csv", "success.png", "robustness.md", "robustness.csv", "robustness.png"):
        assert (out / name).is_file(), name
    table = (out / "success.md").read_text()
    assert "open-loop planner" in table and "run" in table
    assert "cannot grasp" in table and "too large for the gripper" in table  # the crate is reported, not skipped
    rob = (out / "robustness.csv").read_text()
    assert "image blanked" in rob and rob.count("\n") == 1 + 2 * 3
    # run again: every result comes from cells.json, the tables are the same
    r2 = evaluate(
        "--policy",
        str(root / "run"),
        "--objects",
        f"cylinder,{root / 'crate.stl'}",
        "--trials",
        "2",
        "--pose-error",
        "0,0.03",
        "--out",
        str(out),
        *TINY,
    )
    assert r2.returncode == 0, r2.stderr[-3000:]
    assert "(0 results measured, 8 reused" in r2.stdout
    assert (out / "success.md").read_text() == table and (out / "robustness.csv").read_text() == rob


def test_evaluate_missing_inputs_are_one_line(untrained_policy, tmp_path):
    r = evaluate("--policy", str(tmp_path / "nothing"), "--trials", "1")
    assert r.returncode == 2 and "no trained policy" in r.stderr and "Traceback" not in r.stderr
    r = evaluate(
        "--policy",
        str(untrained_policy / "run"),
        "--objects",
        str(tmp_path / "missing.stl"),
        "--trials",
        "1",
        "--out",
        str(tmp_path / "o"),
        *TINY,
    )
    assert r.returncode == 2 and "missing.stl" in r.stderr and "Traceback" not in r.stderr
