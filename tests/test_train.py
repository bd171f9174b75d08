"""The training command on tiny configs (trajectory-only and MDGPS): run folder contents, refusal of
another config's folder, resume equality, the trained policy's checkpoint and recording."""

from __future__ import annotations

import json
import pickle
import random
import subprocess
import sys

import pytest
from conftest import TINY, run_behaviour, tiny_mdgps

from wgps.config import PROJECT_ROOT


def run(*args):
    """``wgps train`` with ``args``, in this process's place (one worker unless ``args`` say)."""
    workers = [] if "--workers" in args else ["--workers", "1"]
    return subprocess.run(
        [sys.executable, "-m", "wgps", "train", *workers, *args], cwd=PROJECT_ROOT, capture_output=True, text=True
    )


@pytest.mark.slow
def test_train_smoke_and_run_folder(tmp_path):
    out = tmp_path / "run"
    r = run("--out", str(out), *TINY)
    assert r.returncode == 0, r.stderr[-2000:]
    for name in ("metrics.csv", "metrics.png", "checkpoint.pkl", "result.json", "config.toml"):
        assert (out / name).is_file(), name
    result = json.loads((out / "result.json").read_text())
    # A 10-step episode (0.25 s) cannot bring the gripper from its start (~17 cm away) to the object:
    # every final rollout is a missed grasp, judged a failure, and reported per rollout.
    final = result["final_rollouts"]
    assert final["rollouts"] == 2 and final["grasp_success"] == 0.0 and final["final_eef_distance_m"] > 0.1
    assert "final controllers" in r.stdout
    again = run("--out", str(out), *TINY)  # same config, no --resume
    assert again.returncode == 2 and "pass --resume" in again.stderr
    other = run("--out", str(out), *TINY, "--cost.w_u", "0.5")
    assert other.returncode == 2 and "another config" in other.stderr and "Traceback" not in other.stderr
    reseeded = run("--out", str(out), *TINY, "--seed", "1")  # --seed sets the config's top-level seed
    assert reseeded.returncode == 2 and "another config" in reseeded.stderr


def test_bad_config_key_is_one_line(tmp_path):
    r = run("--out", str(tmp_path / "x"), "--trajopt.kl_stepp", "0.1")
    assert r.returncode == 2
    assert "unknown config key trajopt.'kl_stepp' (did you mean 'kl_step'?)" in r.stderr and "Traceback" not in r.stderr
    r = run("--out", str(tmp_path / "x"), "--seed", "one")
    assert r.returncode == 2 and "argument --seed: invalid int value: 'one'" in r.stderr and "Traceback" not in r.stderr


def test_a_retired_key_on_the_command_line_is_one_line(tmp_path):
    r = run("--out", str(tmp_path / "x"), "--policy.linear_skip", "true")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines() == [
        "error: config key 'policy.linear_skip' was removed on 2026-12-24: a linear map from the observed state to "
        "the torques beside the FC layers showed no gain; measured in results/vision_mask/linear_skip/ (delete it "
        "from the config file or the command line)"
    ]
    assert not (tmp_path / "x").exists()


CHECKPOINTS = ("checkpoint.prev.pkl", "checkpoint.pkl")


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
    exact = [k for k in keys if k != "sstep_loss"]
    assert _rows(full, exact) == _rows(split, exact)
    if "sstep_loss" in keys:
        # torch's two-thread CPU training is not bit-reproducible under load (once: 0.0032789898 against
        # 0.0032789903 in a CI dry run beside a training); everything the simulation gives stays exact.
        got = [float(v) for (v,) in _rows(split, ("sstep_loss",))]
        assert got == pytest.approx([float(v) for (v,) in _rows(full, ("sstep_loss",))], rel=1e-6)
    return full, split


@pytest.mark.slow
def test_resume_continues_where_it_stopped(tmp_path):
    two = TINY[:]
    two[two.index("--algorithm.iterations") + 1] = "2"
    _resume_equals_uninterrupted(tmp_path, two, ("mean_cost", "final_eef_distance_m", "kl"))


@pytest.mark.slow
def test_a_finished_run_extends_to_more_iterations(tmp_path):
    """One iteration (run to the end, final evaluation included), then ``--resume`` with two: the same
    metrics as two in one go; fewer iterations than completed are refused in one line."""
    two = TINY[:]
    two[two.index("--algorithm.iterations") + 1] = "2"
    full, short = tmp_path / "full", tmp_path / "short"
    assert run("--out", str(full), *two).returncode == 0
    assert run("--out", str(short), *TINY).returncode == 0
    r = run("--out", str(short), *two, "--resume")
    assert r.returncode == 0 and "resuming" in r.stdout, r.stderr[-2000:]
    assert _rows(full) == _rows(short)
    assert json.loads((short / "config.json").read_text())["algorithm"]["iterations"] == 2
    fewer = run("--out", str(short), *TINY, "--resume")
    assert fewer.returncode == 2 and "must be at least 2" in fewer.stderr and "Traceback" not in fewer.stderr


@pytest.mark.slow
def test_mdgps_smoke_resume_and_policy(tmp_path):
    """MDGPS end to end on a tiny config, killed after one iteration and resumed: same metrics, same
    policy; the run folder has the policy, its config snapshot and a recording of its rollout."""
    import torch

    keys = ("mean_cost", "final_eef_distance_m", "kl", "sstep_loss", "sampled_from", "conv_trained")
    # every sample in a random colour: a resume that redrew iteration 0's colours would see other images
    args = tiny_mdgps(tmp_path / "vision") + ["--algorithm.random_colours", "1"]
    full, split = _resume_equals_uninterrupted(tmp_path, args, keys)
    assert [r[-1] for r in _rows(full, keys)] == ["False", "True"]  # frozen conv, then full training
    # Per iteration: where the samples closed, and the S-step's gap to the controllers before and after it.
    for before, after, offset in (
        map(float, r) for r in _rows(full, ("distill_before_nm", "distill_after_nm", "grasp_offset_cm"))
    ):
        assert 0 < after < before and 0 < offset < 100, (before, after, offset)
    for name in (
        "metrics.csv",
        "metrics.png",
        "checkpoint.pkl",
        "result.json",
        "policy.pt",
        "recordings/cylinder.usdc",
    ):
        assert (full / name).is_file(), name
    a, b = (torch.load(p / "policy.pt", weights_only=False) for p in (full, split))
    assert a["config"]["algorithm"]["mode"] == "mdgps" and a["code"]
    for k, v in a["policy"]["net"].items():
        assert torch.equal(v, b["policy"]["net"][k]), k
    result = json.loads((full / "result.json").read_text())
    final = result["final_policy"]["per_object"]["cylinder"]
    # the policy ran in the world for its 10 steps: too short to reach the cylinder, so a judged miss
    assert final["rollouts"] == 2 and final["grasp_success"] == 0.0 and final["final_eef_distance_m"] > 0.1
    assert set(result["seconds"]) >= {"sample", "grasp", "dynamics", "sstep", "iterations"}
    # wgps export-policy writes the policy of either checkpoint: the last is the run's own policy.pt
    from wgps.cli import main

    live = [pickle.loads((full / f).read_bytes())["algorithm"]["policy"]["net"] for f in CHECKPOINTS]
    for which, expected in (("previous", live[0]), ("last", live[1])):
        out = tmp_path / f"{which}.pt"
        assert main(["export-policy", str(full), "--which", which, "--out", str(out)]) == 0
        written = torch.load(out, weights_only=False)
        assert all(torch.equal(written["policy"]["net"][k], v) for k, v in expected.items()), which
        assert written["config"] == a["config"] and written["camera"] == a["camera"]
    assert all(torch.equal(a["policy"]["net"][k], v) for k, v in live[1].items())
    # wgps vision --errors measures the run's pre-trained net on its data set's held-out images
    (dataset,) = (tmp_path / "vision").glob("dataset_*")
    assert main(["vision", "--errors", str(dataset), "--seed", str(a["config"]["seed"])]) == 0


def test_code_segments_name_the_code_of_each_stretch_of_iterations():
    from wgps.train import code_segments

    rows = [{"iteration": i, "code": c} for i, c in enumerate(["a1", "a1", "b2", "b2", "b2"])]
    assert code_segments(rows, "b2") == "a1 (iterations 0-1), b2 (2-4)"
    assert code_segments(rows[2:], "b2") == "b2"
    assert (
        code_segments([{"iteration": 0}, {"iteration": 1, "code": "b2"}], "b2") == "unknown (iterations 0-0), b2 (1-1)"
    )
    assert code_segments([], "c3") == "c3"


def _dict_rows(out):
    import csv

    with open(out / "metrics.csv") as f:
        return list(csv.DictReader(f))


def _train_until_done(out, args, env=None):
    """Run, and after a kill resume (or restart if it died before its first checkpoint) until it finishes."""
    import os

    r = subprocess.run(
        [sys.executable, "-m", "wgps", "train", "--workers", "1", "--out", str(out), *args],
        cwd=PROJECT_ROOT,
        capture_output=True,
        text=True,
        env={**os.environ, **(env or {})},
    )
    killed = r.returncode == -9
    while r.returncode != 0:
        assert r.returncode == -9, r.stderr[-2000:]
        again = ["--resume"] if (out / "checkpoint.pkl").exists() else []
        r = run("--out", str(out), *args, *again)
    return killed


@pytest.mark.slow
def test_killed_anywhere_resumes_bit_identical(tmp_path):
    """kill -9 during sampling, mid-way through writing the checkpoint or metrics.csv, or while plotting,
    then resume: the metrics, result, final controllers and RNG equal an uninterrupted run's."""
    args = TINY[:]
    args[args.index("--algorithm.iterations") + 1] = "3"
    full = tmp_path / "full"
    _train_until_done(full, args)
    expected = run_behaviour(full)
    # Sampling steps 1-10 are iteration 0, 11-20 iteration 1, 21-30 iteration 2; writes and plots count
    # once per iteration. One random step of sampling (fixed seed: the test is repeatable), a checkpoint
    # write and a plot: each process start costs ~15 s, so three points keep the test near 2 minutes.
    step = random.Random(0).randint(11, 30)
    for point in (f"sample:{step}", "write:checkpoint.pkl:2", "plot:3"):
        out = tmp_path / point.replace(":", "_")
        assert _train_until_done(out, args, env={"WGPS_KILL_AT": point}), f"{point} never killed the run"
        assert run_behaviour(out) == expected, point


@pytest.mark.slow
def test_resume_needs_a_checkpoint_and_a_damaged_one_is_named(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    r = run("--out", str(empty), *TINY, "--resume")
    assert r.returncode == 2 and "nothing to resume" in r.stderr and "Traceback" not in r.stderr
    a_file = tmp_path / "file"
    a_file.write_text("x")
    r = run("--out", str(a_file), *TINY)
    assert r.returncode == 2 and "is a file" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.slow
def test_damaged_checkpoint_names_the_way_out(tmp_path):
    two = TINY[:]
    two[two.index("--algorithm.iterations") + 1] = "3"
    out = tmp_path / "run"
    r = run("--out", str(out), *two, "--stop-after", "2")
    assert r.returncode == 0, r.stderr[-2000:]
    assert (out / "checkpoint.prev.pkl").is_file()  # the last two are kept
    (out / "checkpoint.pkl").write_bytes((out / "checkpoint.pkl").read_bytes()[:100])  # truncated
    r = run("--out", str(out), *two, "--resume")
    assert r.returncode == 2 and "is damaged" in r.stderr and "checkpoint.prev.pkl" in r.stderr, r.stderr
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    (out / "checkpoint.prev.pkl").replace(out / "checkpoint.pkl")  # the way out the message names
    r = run("--out", str(out), *two, "--resume")
    assert r.returncode == 0 and "resuming" in r.stdout and "after iteration 0" in r.stdout, r.stderr[-2000:]


@pytest.mark.slow
def test_a_failed_start_does_not_lock_the_folder(tmp_path):
    out = tmp_path / "run"
    r = run("--out", str(out), *TINY, "--scene.object", str(tmp_path / "missing.stl"))
    assert r.returncode == 2 and "missing.stl" in r.stderr
    r = run("--out", str(out), *TINY, "--stop-after", "1")  # the corrected config takes the folder
    assert r.returncode == 0, r.stderr[-2000:]


@pytest.mark.slow
def test_mdgps_with_believed_pose_errors_resumes_exactly(tmp_path):
    """Training with the policy observing a wrong object pose (its own RNG stream, checkpointed) runs,
    and a kill after the first iteration resumes to the same numbers."""
    args = tiny_mdgps(tmp_path / "vision") + [
        "--algorithm.pose_error_radius",
        "0.03",
        "--algorithm.pose_error_yaw",
        "0.3",
    ]
    keys = ("mean_cost", "final_eef_distance_m", "kl", "sstep_loss")
    full, _ = _resume_equals_uninterrupted(tmp_path, args, keys)
    plain = tmp_path / "plain"
    no_errors = ["--algorithm.pose_error_radius", "0", "--algorithm.pose_error_yaw", "0"]
    assert run("--out", str(plain), *tiny_mdgps(tmp_path / "vision"), *no_errors).returncode == 0
    # Iteration 0 samples the controllers, which act on the true state: the same samples and cost as
    # without errors. The policy learns from another observation, so its S-step loss differs.
    assert _rows(full, ("mean_cost",))[0] == _rows(plain, ("mean_cost",))[0]
    assert _rows(full, ("sstep_loss",)) != _rows(plain, ("sstep_loss",))


def test_learner_threads_follow_omp_num_threads(monkeypatch):
    """Two jobs at once set OMP_NUM_THREADS=1 so their torch threads do not fight over the cores."""
    import os

    from wgps.cores import learner_threads

    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert learner_threads() == 1
    monkeypatch.delenv("OMP_NUM_THREADS")
    assert learner_threads() == max(1, os.cpu_count() or 1)
    monkeypatch.setenv("OMP_NUM_THREADS", "many")
    assert learner_threads() == max(1, os.cpu_count() or 1)


@pytest.mark.slow
def test_two_ray_workers_give_the_numbers_of_one(tmp_path):
    """Two objects (a job each, so each of two Ray actors runs one) train to the same metrics and
    final controllers as the same run in this process: a job's noise comes from its own seed."""
    args = TINY[:]
    args[args.index("--algorithm.iterations") + 1] = "2"
    args += ["--algorithm.objects", '["cylinder", "cube"]']
    one, two = tmp_path / "one", tmp_path / "two"
    r = run("--out", str(one), *args, "--workers", "1")
    assert r.returncode == 0, r.stderr[-2000:]
    r = run("--out", str(two), *args, "--workers", "2")
    assert r.returncode == 0, r.stderr[-3000:]
    keys = ("mean_cost", "final_eef_distance_m", "kl", "eta", "grasp_success")
    assert _rows(one, keys) == _rows(two, keys)
    assert run_behaviour(one) == run_behaviour(two)


def test_the_final_evaluation_draws_distinct_placements():
    """Noise-free at random placements, the final evaluation's worlds stand at distinct placements (not
    the last iteration's, repeated per sample), within the spread, the same on every call; noisy, the
    training's worlds."""
    import numpy as np

    from wgps.config import WorldConfig, load_config
    from wgps.mdgps import MDGPSAlgorithm

    cfg = load_config(WorldConfig, "configs/mdgps_cylinder.toml", ["algorithm.objects=['cylinder']"])
    algo = MDGPSAlgorithm(cfg)
    placements, conds = algo.final_placements("cylinder", noisy=False)
    n = cfg.algorithm.conditions_per_object * cfg.algorithm.samples_per_condition
    assert placements.shape == (n, 3) and len(np.unique(placements, axis=0)) == n and len(conds) == n
    assert np.abs(placements[:, :2]).max() <= cfg.algorithm.placement_spread
    assert np.array_equal(placements, algo.final_placements("cylinder", noisy=False)[0])
    assert np.array_equal(algo.final_placements("cylinder", noisy=True)[0], algo.placements("cylinder")[0])
