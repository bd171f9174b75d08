"""The training command on tiny configs (trajectory-only and MDGPS): run folder contents, refusal of
another config's folder, resume equality, the trained policy's checkpoint and recording."""

from __future__ import annotations

import json
import subprocess
import sys

from wgps.config import PROJECT_ROOT

TINY = [
    "--config",
    "configs/trajopt_cylinder.toml",
    "--sim.horizon",
    "10",
    "--scene.conditions",
    "[[0.0, 0.0, 0.0]]",
    "--algorithm.iterations",
    "1",
    "--algorithm.samples_per_condition",
    "2",
    "--grasp.close_steps",
    "2",
    "--grasp.return_steps",
    "2",
    "--grasp.hold_steps",
    "1",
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


def tiny_mdgps(vision_dir) -> list[str]:
    return [
        "--config",
        "configs/mdgps_cylinder.toml",
        "--sim.horizon",
        "10",
        "--scene.conditions",
        "[[0.0, 0.0, 0.0]]",
        "--algorithm.iterations",
        "2",
        "--algorithm.frozen_conv_iterations",
        "1",  # both S-step phases run
        "--algorithm.samples_per_condition",
        "2",
        "--policy.sstep_iterations",
        "10",
        "--policy.full_sstep_iterations",
        "2",
        "--policy.batch_size",
        "8",
        "--vision.images",
        "6",
        "--vision.epochs",
        "1",
        "--vision.dir",
        str(vision_dir),
        "--grasp.close_steps",
        "2",
        "--grasp.return_steps",
        "2",
        "--grasp.hold_steps",
        "1",
    ]


def _rows(path, keys=("mean_cost", "final_eef_distance_m", "kl")):
    import csv

    with open(path / "metrics.csv") as f:
        return [tuple(r[k] for k in keys) for r in csv.DictReader(f)]


def _resume_equals_uninterrupted(tmp_path, args, keys):
    """Two iterations in one go equal one iteration, then a resumed second (same seed)."""
    full, split = tmp_path / "full", tmp_path / "split"
    r = run("--out", str(full), *args)
    assert r.returncode == 0, r.stderr[-2000:]
    first = run("--out", str(split), *args, "--stop-after", "1")  # as if killed after iteration 0
    assert first.returncode == 0, first.stderr[-2000:]
    resumed = run("--out", str(split), *args, "--resume")
    assert resumed.returncode == 0 and "resuming" in resumed.stdout, resumed.stderr[-2000:]
    assert _rows(full, keys) == _rows(split, keys)
    return full, split


def test_resume_continues_where_it_stopped(tmp_path):
    two = TINY[:]
    two[two.index("--algorithm.iterations") + 1] = "2"
    _resume_equals_uninterrupted(tmp_path, two, ("mean_cost", "final_eef_distance_m", "kl"))


def test_mdgps_smoke_resume_and_policy(tmp_path):
    """MDGPS end to end on a tiny config, killed after one iteration and resumed: same metrics, same
    policy; the run folder has the policy, its config snapshot and a recording of its rollout."""
    import torch

    keys = ("mean_cost", "final_eef_distance_m", "kl", "sstep_loss", "sampled_from", "conv_trained")
    full, split = _resume_equals_uninterrupted(tmp_path, tiny_mdgps(tmp_path / "vision"), keys)
    assert [r[-1] for r in _rows(full, keys)] == ["False", "True"]  # frozen conv, then full training
    for name in (
        "metrics.csv",
        "metrics.png",
        "checkpoint.pkl",
        "result.json",
        "policy.pt",
        "recordings/cylinder.usda",
    ):
        assert (full / name).is_file(), name
    a, b = (torch.load(p / "policy.pt", weights_only=False) for p in (full, split))
    assert a["config"]["algorithm"]["mode"] == "mdgps" and a["code"]
    for k, v in a["policy"]["net"].items():
        assert torch.equal(v, b["policy"]["net"][k]), k
    result = json.loads((full / "result.json").read_text())
    final = result["final_policy"]["per_object"]["cylinder"]
    assert final["rollouts"] == 2 and 0.0 < final["final_eef_distance_m"] < 0.5  # the policy ran in the world
    assert set(result["seconds"]) >= {"sample", "grasp", "dynamics", "sstep", "iterations"}


def test_code_segments_name_the_code_of_each_stretch_of_iterations():
    from wgps.train import code_segments

    rows = [{"iteration": i, "code": c} for i, c in enumerate(["a1", "a1", "b2", "b2", "b2"])]
    assert code_segments(rows, "b2") == "a1 (iterations 0-1), b2 (2-4)"
    assert code_segments(rows[2:], "b2") == "b2"
    assert (
        code_segments([{"iteration": 0}, {"iteration": 1, "code": "b2"}], "b2") == "unknown (iterations 0-0), b2 (1-1)"
    )
    assert code_segments([], "c3") == "c3"
