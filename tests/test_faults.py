"""Faults of the run's own parts: a Ray worker that dies mid-job, the learner stopped or killed while
its workers run, a failed write, a damaged or foreign cache, and inputs that are numbers but describe no
task. Each is injected for real (a SIGKILL, a signal, a failing write) and must end in the same numbers
or in one line, with nothing left behind."""

from __future__ import annotations

import csv
import os
import pickle
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest
from conftest import TINY, run_behaviour, tiny_mdgps

from wgps.config import PROJECT_ROOT

#: Two objects: a job each, so each of two Ray actors runs one.
TWO_OBJECTS = ["--algorithm.objects", '["cylinder", "cube"]']
#: The tiny trajectory run (conftest) on both.
TINY_TWO = [*TINY, *TWO_OBJECTS]


#: A committed policy (the all-primitives set's) for the commands that read one.
POLICY = "results/policies/primitives.pt"


def _env(**extra) -> dict:
    return {**os.environ, **extra}


def train(out: Path, *args, env=None) -> subprocess.CompletedProcess:
    """``wgps train --out out`` with ``args`` (the tiny trajectory run :data:`TINY_TWO` on two workers unless
    ``args`` name a config and workers)."""
    base = [] if "--config" in args else ["--workers", "2", *TINY_TWO]
    return subprocess.run(
        [sys.executable, "-m", "wgps", "train", "--out", str(out), *base, *args],
        cwd=PROJECT_ROOT,
        capture_output=True,
        text=True,
        env=env or _env(),
    )


def _tagged(tag: str) -> list[int]:
    """The processes (pids) whose environment carries ``WGPS_TEST_TAG=tag``: the run and all it started."""
    found = []
    for env in Path("/proc").glob("[0-9]*/environ"):
        try:
            if f"WGPS_TEST_TAG={tag}".encode() in env.read_bytes().split(b"\0"):
                found.append(int(env.parent.name))
        except OSError:  # gone, or not ours to read
            continue
    return found


def _wait_gone(tag: str, seconds: float = 60.0) -> list[int]:
    deadline = time.monotonic() + seconds
    while (left := _tagged(tag)) and time.monotonic() < deadline:
        time.sleep(0.5)
    return left


def _policy_weights(out: Path) -> list[bytes]:
    import torch

    def flat(tree):
        if isinstance(tree, dict):
            return [b for key in sorted(tree) for b in flat(tree[key])]
        return [tree.numpy().tobytes() if isinstance(tree, torch.Tensor) else repr(tree).encode()]

    return flat(torch.load(out / "policy.pt", map_location="cpu", weights_only=False)["policy"])


@pytest.mark.slow
def test_a_worker_killed_mid_iteration_is_replaced_and_the_numbers_do_not_change(tmp_path):
    """MDGPS on two Ray workers; one actor dies (SIGKILL) in the middle of its second job's sampling, Ray
    restarts it and retries the job: metrics.csv, the final controllers and policy.pt equal those of the
    run where nothing died (the learner on one thread, so its S-steps are bit-reproducible)."""
    args = ["--workers", "2", *tiny_mdgps(tmp_path / "vision"), *TWO_OBJECTS]
    one_thread = {"OMP_NUM_THREADS": "1"}
    plain = train(tmp_path / "plain", *args, env=_env(**one_thread))
    assert plain.returncode == 0, plain.stderr[-2000:]
    once = tmp_path / "killed-once"
    r = train(tmp_path / "killed", *args, env=_env(WGPS_KILL_AT="sample:15", WGPS_KILL_ONCE=str(once), **one_thread))
    assert r.returncode == 0, r.stderr[-2000:]
    assert once.exists(), "no worker was killed"
    assert "Traceback" not in r.stderr
    assert run_behaviour(tmp_path / "killed") == run_behaviour(tmp_path / "plain")
    assert _policy_weights(tmp_path / "killed") == _policy_weights(tmp_path / "plain")


@pytest.mark.slow
def test_a_job_that_kills_its_worker_twice_ends_the_run_with_one_line(tmp_path):
    tag = uuid.uuid4().hex
    r = train(tmp_path / "run", "--algorithm.iterations", "2", env=_env(WGPS_KILL_AT="job:1", WGPS_TEST_TAG=tag))
    assert r.returncode == 2, r.stderr[-2000:]
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("error: the job of iteration 0, ") and "failed twice" in last, last
    assert "Traceback" not in r.stderr
    assert _wait_gone(tag) == []


@pytest.mark.slow
@pytest.mark.parametrize("how", [signal.SIGTERM, signal.SIGKILL])
def test_a_stopped_learner_leaves_no_ray_process_behind(tmp_path, how):
    """The learner gets SIGTERM (or SIGKILL) while its two actors sample: no process of the run is left
    (SIGTERM: it says so in one line and keeps its last checkpoint)."""
    tag = uuid.uuid4().hex
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "wgps",
            "train",
            "--workers",
            "2",
            "--out",
            str(tmp_path / "run"),
            *TINY_TWO,
            "--algorithm.iterations",
            "50",
        ],
        cwd=PROJECT_ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(WGPS_TEST_TAG=tag),
    )
    deadline = time.monotonic() + 240
    while not (tmp_path / "run" / "checkpoint.pkl").exists():  # actors started, an iteration done
        assert p.poll() is None and time.monotonic() < deadline, p.communicate()[1][-2000:]
        time.sleep(0.5)
    assert len(_tagged(tag)) > 3  # the learner, Ray's own processes and the two actors
    p.send_signal(how)
    _, err = p.communicate(timeout=120)
    if how == signal.SIGTERM:
        assert p.returncode == 128 + signal.SIGTERM, err[-2000:]
        assert err.strip().splitlines()[-1] == "terminated (SIGTERM)" and "Traceback" not in err
    assert _wait_gone(tag) == []


# -- storage ------------------------------------------------------------------------------------------


def test_a_failed_write_keeps_the_previous_version_and_says_so_in_one_line(tmp_path, monkeypatch):
    from wgps.errors import WgpsError
    from wgps.files import atomic_write

    path = tmp_path / "metrics.csv"
    atomic_write(path, "old\n")
    monkeypatch.setenv("WGPS_FAIL_WRITE", "metrics.csv")
    with pytest.raises(WgpsError) as err:
        atomic_write(path, "new and longer\n" * 1000)
    msg = str(err.value)
    assert str(path) in msg and "No space left on device" in msg and "previous version is unchanged" in msg
    assert "\n" not in msg
    assert path.read_text() == "old\n" and sorted(p.name for p in tmp_path.iterdir()) == ["metrics.csv"]
    with pytest.raises(WgpsError, match="nothing was written"):
        atomic_write(tmp_path / "metrics.csv.d" / "metrics.csv", "x")  # a folder that is not there
    monkeypatch.delenv("WGPS_FAIL_WRITE")
    atomic_write(path, "new\n")
    assert path.read_text() == "new\n"


def test_a_failed_writer_of_a_named_file_keeps_the_previous_version(tmp_path, monkeypatch):
    """atomic_output, for writers that want a file name (a figure, an image, a USD layer): the writer's
    own failure, and a full disk after it wrote, both leave the old file and no temporary."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from wgps.errors import WgpsError
    from wgps.files import atomic_output

    path = tmp_path / "plot.png"
    fig = plt.figure()
    with atomic_output(path) as tmp:
        fig.savefig(tmp)
    before = path.read_bytes()
    assert before.startswith(b"\x89PNG")
    with pytest.raises(WgpsError, match="plot.png: disk quota exceeded"):
        with atomic_output(path) as tmp:
            tmp.write_bytes(b"half a png")
            raise OSError(122, "disk quota exceeded")
    monkeypatch.setenv("WGPS_FAIL_WRITE", "plot.png")
    with pytest.raises(WgpsError, match="No space left"):
        with atomic_output(path) as tmp:
            fig.savefig(tmp)
    plt.close(fig)
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["plot.png"]


def test_a_failed_write_of_the_cell_cache_keeps_its_cells(tmp_path, monkeypatch):
    from wgps.errors import WgpsError
    from wgps.evaluate.cache import CellCache

    path = tmp_path / "cells.json"
    cache = CellCache(path)
    cache.put("k1", {"variant": "v"}, [{"success": True}])
    monkeypatch.setenv("WGPS_FAIL_WRITE", "cells.json")
    with pytest.raises(WgpsError, match="cells.json"):
        cache.put("k2", {"variant": "v"}, [{"success": False}])
    assert set(CellCache(path).cells) == {"k1"}


def test_every_file_the_package_writes_goes_through_the_atomic_writers():
    """No module but wgps.files opens a file for writing, or hands a writer (a figure, an image, numpy,
    USD) a path of its own: each writes at the temporary path of atomic_output, or gives atomic_write
    its bytes."""
    import re

    raw = re.compile(
        r"\.write_text\(|\.write_bytes\(|open\([^)]*[\"'][wa]b?[\"']|\.savefig\((?!tmp)|np\.savez?(_compressed)?\((?!tmp)"
        r"|Image\.fromarray\([^)]*\)\.save\((?!tmp)|\.Export\((?!str\(tmp\))|Stage\.CreateNew\("
    )
    found = []
    for path in sorted((PROJECT_ROOT / "wgps").rglob("*.py")):
        if path.name == "files.py":
            continue
        lines = path.read_text().splitlines() + [""]
        for n, line in enumerate(lines[:-1], 1):
            code = line.split("#")[0]
            if code.rstrip().endswith("("):  # a call whose arguments start on the next line
                code = code.rstrip() + lines[n].strip()
            if raw.search(code) and "open(tmp" not in code:
                found.append(f"{path.relative_to(PROJECT_ROOT)}:{n}: {line.strip()}")
    # The stage author writes the temporary file make_stage hands it (wgps.cli.scenes).
    found = [f for f in found if "Usd.Stage.CreateNew(str(out))" not in f or "cli/scenes.py" not in f]
    assert found == []


@pytest.mark.slow
def test_a_full_disk_mid_run_ends_in_one_line_and_the_run_resumes_to_the_same_numbers(tmp_path):
    """The second iteration's checkpoint fails to write (as on a full disk): one line naming it, the first
    iteration's checkpoint and metrics intact, no temporary file; --resume then ends where a run without
    the fault ends. (A derived file, metrics.csv or .png, that fails is a warning: the checkpoint holds it.)"""
    args = ["--workers", "1", *TINY_TWO, "--algorithm.iterations", "3"]
    plain = train(tmp_path / "plain", *args)
    assert plain.returncode == 0, plain.stderr[-2000:]
    out = tmp_path / "full-disk"
    r = train(out, *args, env=_env(WGPS_FAIL_WRITE="checkpoint.pkl:2"))
    assert r.returncode == 2, r.stderr[-2000:]
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith(f"error: could not write {out / 'checkpoint.pkl'}: No space left on device"), last
    assert "previous version is unchanged" in last and "Traceback" not in r.stderr
    with open(out / "checkpoint.pkl", "rb") as f:
        assert pickle.load(f)["iteration"] == 0
    with open(out / "metrics.csv") as f:
        assert [row["iteration"] for row in csv.DictReader(f)] == ["0"]
    assert not list(out.glob("*.tmp*"))
    r = train(out, *args, "--resume")
    assert r.returncode == 0, r.stderr[-2000:]
    assert run_behaviour(out) == run_behaviour(tmp_path / "plain")


# -- inputs that are numbers but describe no task -----------------------------------------------------


def _task(overrides=()):
    import math as m

    from wgps.config import WorldConfig, load_config
    from wgps.scene.robot import GripperGeometry, build_right_arm_urdf, find_package_urdf
    from wgps.scene.stage import load_task

    cfg = load_config(WorldConfig, "configs/mdgps_cylinder.toml", list(overrides))
    task = load_task(cfg.scene)
    gripper = GripperGeometry(pad_tilt=m.radians(cfg.gripper.pad_tilt_deg))
    return cfg, task, build_right_arm_urdf(find_package_urdf(task.robot_urdf), gripper), gripper


def _problems(cfg, task, robot, gripper, placements):
    import numpy as np

    from wgps.scene.feasibility import task_problems

    return task_problems(cfg, task, robot, gripper, np.array(placements, dtype=float), "the cylinder")


def test_every_shipped_training_set_and_the_evaluation_spread_are_feasible():
    from wgps.config import WorldConfig, load_config
    from wgps.scene.feasibility import check_task
    from wgps.train import check_training_task

    for config in sorted((PROJECT_ROOT / "configs").glob("*.toml")):
        check_training_task(load_config(WorldConfig, str(config), []))
    for obj in ("cylinder", "nut", "duck", "mechanical_part"):
        check_task(load_config(WorldConfig, None, [f"scene.object={obj}"]), spread=0.05)


def test_a_placement_off_the_table_names_the_range_that_fits():
    import re

    cfg, task, robot, gripper = _task()
    (msg,) = [p for p in _problems(cfg, task, robot, gripper, [[0.6, 0.0, 0.0]]) if "off the table" in p]
    lo, hi = (float(v) for v in re.search(r"keep dx within \[([-+.\d]+), ([-+.\d]+)\] m", msg).groups())
    assert lo < 0 < hi
    for dx in (lo + 0.002, hi - 0.002):  # the range it names fits (on the table; the camera may disagree)
        assert not [p for p in _problems(cfg, task, robot, gripper, [[dx, 0, 0]]) if "off the table" in p]
    for dx in (lo - 0.002, hi + 0.002):
        assert [p for p in _problems(cfg, task, robot, gripper, [[dx, 0, 0]]) if "off the table" in p]


def test_a_placement_beyond_the_arms_reach_is_refused():
    import dataclasses

    import numpy as np

    from wgps.scene.feasibility import arm_reach

    cfg, task, robot, gripper = _task()
    shoulder, reach = arm_reach(robot, gripper)
    assert 1.0 < reach < 1.5  # Baxter's arm with the gripper, summed link by link
    assert _problems(cfg, task, robot, gripper, [[0, 0, 0]]) == []
    back = task.robot_base.copy()
    back[0, 3] -= 1.0  # the robot a metre further from the table
    far = dataclasses.replace(task, robot_base=back)
    (msg,) = _problems(cfg, far, robot, gripper, [[0, 0, 0]])
    assert "beyond its reach of" in msg and f"{reach:.3f} m" in msg, msg
    dist = float(msg.split("top is ")[1].split(" m")[0])
    assert dist > reach and np.isfinite(dist)


def test_a_spread_beyond_the_cameras_view_names_the_spread_that_fits():
    import re

    from wgps.errors import WgpsError
    from wgps.scene.feasibility import check_task

    cfg = _task()[0]
    with pytest.raises(WgpsError, match="outside the camera's view") as err:
        check_task(cfg, spread=0.2, what="the cylinder")
    fits = float(re.search(r"a spread up to ([.\d]+) m keeps", str(err.value)).group(1))
    assert 0.05 < fits < 0.2
    check_task(cfg, spread=fits)
    with pytest.raises(WgpsError):
        check_task(cfg, spread=fits + 0.003)


def test_a_camera_that_sees_no_table_and_a_grip_too_weak_to_hold_are_refused():
    import dataclasses

    import numpy as np

    cfg, task, robot, gripper = _task()
    up = task.camera.camera_to_world.copy()
    up[:3, :3] = np.diag([1.0, -1.0, -1.0]) @ np.eye(3)  # looking straight up (its -Z is world +Z)
    blind = dataclasses.replace(task, camera=dataclasses.replace(task.camera, camera_to_world=up))
    found = _problems(cfg, blind, robot, gripper, [[0, 0, 0]])
    assert any("sees no part of the table" in p for p in found), found
    weak, task, robot, gripper = _task(["gripper.grip_force=0.2"])
    (msg,) = _problems(weak, task, robot, gripper, [[0, 0, 0]])
    holds = 2 * weak.sim.contact_mu * 0.2 / 9.81
    assert "more than the grip can hold" in msg and f"{holds:.3f} kg" in msg, msg


def test_training_an_infeasible_task_is_one_line_before_any_folder_or_compute(tmp_path):
    out = tmp_path / "run"
    r = train(out, "--workers", "1", *TINY_TWO, "--scene.conditions", "[[0.0, 0.0, 0.0], [0.6, 0.0, 0.0]]")
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr[-2000:]
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith("error: cylinder (scene.conditions) at [dx, dy, yaw] = [+0.600") and "off the table" in line
    assert not out.exists()


@pytest.mark.slow
def test_evaluating_at_a_spread_beyond_the_camera_is_one_line_before_any_cell(tmp_path):
    out = tmp_path / "eval"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "wgps",
            "evaluate",
            "--objects",
            "cylinder",
            "--trials",
            "2",
            "--spread",
            "0.3",
            "--workers",
            "1",
            "--out",
            str(out),
        ],
        cwd=PROJECT_ROOT,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr[-2000:]
    line = r.stderr.strip().splitlines()[-1]
    assert line.startswith("error: --objects cylinder at [dx, dy, yaw]") and "camera's view" in line, line
    assert not (out / "cells.json").exists()


@pytest.mark.slow
@pytest.mark.parametrize(
    "command",
    [
        "train --workers 1 --config configs/trajopt_cylinder.toml",
        "evaluate --objects cylinder --trials 1 --workers 1",
        "demo --objects cylinder",
        "vision",
        "parts --set dev",
        "grasp-table --objects cylinder",
        f"reach-profile --policy {POLICY}",
        "compare-dynamics prediction",
        "compare-dynamics trajopt",
        "scenes",
    ],
)
def test_an_output_path_that_cannot_be_written_is_one_line_in_every_command(tmp_path, command):
    """--out below a regular file (no folder can be made there): one line, before any compute. (export-policy
    writes through atomic_write, tested above; it needs a run folder with checkpoints, none committed.)"""
    a_file = tmp_path / "a_file"
    a_file.write_text("not a folder")
    r = subprocess.run(
        [sys.executable, "-m", "wgps", *command.split(), "--out", str(a_file / "out")],
        cwd=PROJECT_ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr[-2000:]
    line = r.stderr.strip().splitlines()[-1]
    assert line.startswith("error: ") and str(a_file) in line and "Not a directory" in line, line
