"""The command line ``wgps <command>``: the registry, the shared flags, help and errors, and a smoke run of
every command cheap enough (the others' runs are in their own tests: train, evaluate, demo, inspect, parts).

The quick ones run in this process (``wgps.cli.main`` returns the exit status); ``wgps --help`` and the
old ``python -m wgps.<command>`` entry points in subprocesses, where no Warp is loaded yet.
"""

from __future__ import annotations

import ast
import csv
import importlib
import json
import math
import os
import subprocess
import sys

import pytest

from wgps.cli import COMMANDS, SHARED_FLAGS, help_line, main
from wgps.config import PROJECT_ROOT

WGPS = [sys.executable, "-m", "wgps"]

#: (command line after ``wgps``, the module it runs): every command, and every target of those with targets
ENTRIES = [
    entry
    for name, path in COMMANDS.items()
    for entry in (
        [([name, t], p) for t, p in importlib.import_module(path).TARGETS.items()]
        if hasattr(importlib.import_module(path), "TARGETS")
        else [([name], path)]
    )
]


def _run(*args: str, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([*WGPS, *args], cwd=PROJECT_ROOT, capture_output=True, text=True, **kwargs)


@pytest.mark.parametrize("words,module", ENTRIES, ids=[" ".join(w) for w, _ in ENTRIES])
def test_every_command_has_help_and_its_usage_line(words, module, capsys):
    """``wgps CMD --help`` exits 0 and prints the module's docstring, whose first line is the help line and
    whose next paragraph is the exact ``wgps CMD ...`` usage; it takes only known shared flags."""
    mod = importlib.import_module(module)
    first, _, rest = mod.__doc__.partition("\n")
    usage = rest.strip().splitlines()[0]
    assert first.strip() and usage.startswith("wgps " + " ".join(words)), (first, usage)
    assert set(getattr(mod, "SHARED", {})) <= set(SHARED_FLAGS)
    assert callable(mod.add_arguments) and callable(mod.run)
    assert main([*words, "--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: wgps {' '.join(words)}") and usage in out and "--verbose" in out


def test_help_lines_are_the_docstrings_first_lines():
    for name, module in COMMANDS.items():
        assert help_line(name) == importlib.import_module(module).__doc__.splitlines()[0], name


def test_wgps_help_loads_neither_warp_nor_torch():
    code = (
        "import sys\nfrom wgps.cli import main\nassert main(['--help']) == 0\n"
        "print(sorted(m for m in ('warp', 'torch', 'newton', 'pxr', 'ray') if m in sys.modules))"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=PROJECT_ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    table, loaded = r.stdout.rsplit("\n", 2)[0], r.stdout.strip().splitlines()[-1]
    assert loaded == "[]", loaded
    for name in COMMANDS:
        assert f"  {name} " in table, name


def test_bare_wgps_prints_the_table_and_exits_2():
    r = _run()
    assert r.returncode == 2 and r.stdout == ""
    assert all(f"  {name} " in r.stderr for name in COMMANDS)


def test_unknown_command_gets_one_line_and_a_suggestion(capsys):
    assert main(["trian"]) == 2
    err = capsys.readouterr().err
    assert err == "wgps: unknown command 'trian' (did you mean 'train'?)\n"
    assert main(["frobnicate"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "unknown command 'frobnicate' (commands: train, evaluate" in err[0]


def test_usage_errors_and_refused_overrides_are_one_line(capsys):
    assert main(["evaluate", "--seed", "one"]) == 2  # argparse: usage and its error line
    assert "argument --seed: invalid int value: 'one'" in capsys.readouterr().err
    assert main(["paired", "a.csv", "b.csv", "--sim.horizon", "3"]) == 2
    assert capsys.readouterr().err == "error: wgps paired takes no config overrides (got --sim.horizon)\n"
    assert main(["bench"]) == 2  # a target is required
    assert "TARGET" in capsys.readouterr().err


def test_old_entry_points_forward_to_the_commands():
    """``python -m wgps.train`` (.evaluate, .demo, .policy.vision) is ``wgps train`` (...) with the same arguments."""
    old = {"train": "wgps.train", "evaluate": "wgps.evaluate", "demo": "wgps.demo", "vision": "wgps.policy.vision"}
    procs = {
        name: subprocess.Popen(
            [sys.executable, "-m", module, "--help"], cwd=PROJECT_ROOT, stdout=subprocess.PIPE, text=True
        )
        for name, module in old.items()
    }
    for name, proc in procs.items():
        out, _ = proc.communicate(timeout=300)
        assert proc.returncode == 0 and out.startswith(f"usage: wgps {name}"), (name, out[:300])


def test_config_prints_every_key_as_text_and_markdown(capsys):
    from wgps import config_help

    assert main(["config"]) == 0
    text = capsys.readouterr().out
    keys = [line.split()[0][2:] for line in text.splitlines() if line.startswith("  --")]
    assert text.strip() == config_help().strip() and "sim.horizon" in keys
    assert main(["config", "--markdown"]) == 0
    md = capsys.readouterr().out
    assert md.startswith("# Configuration reference") and "## `[sim]`" in md
    assert [line.split("`")[1] for line in md.splitlines() if line.startswith("| `")] == keys


def test_scenes_regenerates_the_checked_in_stage_and_primitives(tmp_path, capsys):
    """``wgps scenes`` is deterministic: the stage and the analytic objects come out byte-identical (the
    meshes depend on the installed mesh libraries' versions)."""
    assert main(["scenes", "--out", str(tmp_path)]) == 0
    assert f"wrote {tmp_path / 'task.usda'}" in capsys.readouterr().out
    scenes = PROJECT_ROOT / "scenes"
    assert (tmp_path / "task.usda").read_bytes() == (scenes / "task.usda").read_bytes()
    for name in ("cylinder.usda", "cube.usda", "sphere.usda", "nut.usda"):
        assert (tmp_path / "objects" / name).read_bytes() == (scenes / "objects" / name).read_bytes(), name
    assert sorted(p.name for p in (tmp_path / "objects").iterdir()) == sorted(
        p.name for p in (scenes / "objects").glob("*.usda")
    )
    view = tmp_path / "far.usda"
    args = ["scenes", "stage", "--out", str(view), "--camera-eye", "1.4,-0.3,1.25", "--camera-vfov", "40"]
    assert main(args) == 0 and view.read_bytes() != (scenes / "task.usda").read_bytes()
    assert main(["scenes", "stage", "--camera-eye", "1,2"]) == 2  # argparse: needs x,y,z


def test_study_export_policy_and_vision_errors_refuse_bad_inputs_in_one_line(tmp_path, capsys):
    assert main(["study", "--sets", "cylinder,nosuchset", "--runs", str(tmp_path)]) == 2
    assert "no config for training set(s) ['nosuchset']" in capsys.readouterr().err
    assert main(["export-policy", str(tmp_path)]) == 2
    assert capsys.readouterr().err.startswith("error: --out FILE.pt is required")
    assert main(["export-policy", str(tmp_path), "--out", str(tmp_path / "p.pt")]) == 2
    assert "no trained policy" in capsys.readouterr().err
    assert main(["vision", "--errors", str(tmp_path)]) == 2
    assert "not a complete vision data set" in capsys.readouterr().err


def _finite_numbers(value) -> bool:
    if isinstance(value, dict):
        return all(_finite_numbers(v) for v in value.values())
    if isinstance(value, list):
        return all(_finite_numbers(v) for v in value)
    return not isinstance(value, float) or math.isfinite(value)


@pytest.mark.slow
def test_bench_world_smoke_is_quiet_unless_verbose():
    """``--smoke`` runs one tiny batch and checks its figures; Warp's module-load lines show only with
    ``--verbose`` (both runs at once)."""
    procs = [
        subprocess.Popen(
            [*WGPS, "bench", "world", "--smoke", "--json", *extra],
            cwd=PROJECT_ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for extra in ([], ["--verbose"])
    ]
    (quiet_out, quiet_err), (loud_out, loud_err) = (p.communicate(timeout=600) for p in procs)
    assert [p.returncode for p in procs] == [0, 0], quiet_err[-2000:] + loud_err[-2000:]
    result = json.loads(quiet_out)
    assert result["batches"][0]["worlds"] == 1 and _finite_numbers(result)
    assert "Module " not in quiet_out + quiet_err and "Warp 1." not in quiet_out + quiet_err
    assert "Module " in loud_out + loud_err  # Warp's "Module ... load on device 'cpu'" lines


@pytest.mark.slow
@pytest.mark.parametrize(
    "args",
    [
        ["bench", "dynamics", "--smoke", "--json"],
        ["bench", "sampling", "--smoke", "--json"],
        ["bench", "threads", "--threads", "1", "--jobs", "1", "--steps", "1", "--json"],
        ["check-device", "--device", "cpu", "--worlds", "2"],
    ],
    ids=lambda a: " ".join(a[:2]),
)
def test_smoke_runs_print_finite_json(args):
    r = _run(*args, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert r.returncode == 0, r.stderr[-3000:]
    result = json.loads(r.stdout)
    assert _finite_numbers(result), result


@pytest.mark.slow
def test_compare_dynamics_linearisation_smoke_times_and_checks_every_method(tmp_path):
    r = _run("compare-dynamics", "linearisation", "--smoke", "--json", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads(r.stdout)
    assert all(res[f"{m}_s_per_episode"] > 0 for m in ("tape", "fd", "mujoco"))
    rows = list(csv.DictReader(open(tmp_path / "linearisation.csv")))
    assert len(rows) == res["horizon"] - 1
    # In free motion every method agrees with its simulator's central differences.
    free = [r for r in rows if r["phase"] == "free motion"]
    assert free and all(float(r["tape_error"]) < 1e-2 and float(r["mujoco_error"]) < 1e-2 for r in free)
    assert (tmp_path / "linearisation.png").stat().st_size > 1000


@pytest.mark.slow
def test_compare_dynamics_smoke_writes_finite_tables(tmp_path):
    r = _run("compare-dynamics", "prediction", "--smoke", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr[-3000:]
    rows = list(csv.DictReader(open(tmp_path / "compare_dynamics.csv")))
    assert [r["mode"] for r in rows] == ["analytic", "analytic-fd", "fitted", "analytic+fitted"]
    assert all(math.isfinite(float(r[c])) for r in rows for c in ("one_step_error", "k_step_error"))
    assert (tmp_path / "compare_dynamics.png").stat().st_size > 1000


def test_command_modules_never_edit_sys_path():
    """The commands import the installed package; none puts a checkout on ``sys.path`` (the tools did)."""

    def is_sys_path(node) -> bool:
        return isinstance(node, ast.Attribute) and node.attr == "path" and getattr(node.value, "id", "") == "sys"

    for path in sorted((PROJECT_ROOT / "wgps" / "cli").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            edits = isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and is_sys_path(node.func.value)
            edits |= isinstance(node, ast.Assign | ast.AugAssign) and any(
                is_sys_path(getattr(t, "value", t)) for t in getattr(node, "targets", [getattr(node, "target", None)])
            )
            assert not edits, f"{path.relative_to(PROJECT_ROOT)}:{node.lineno} edits sys.path"
    assert not list((PROJECT_ROOT / "tools").glob("*.py")), "the tools are commands now: wgps --help"


def test_inspect_summarises_a_recording(tmp_path):
    """``wgps inspect`` on a rollout recording (a stage with time samples) says what it holds instead of
    asking it for a table and a camera."""
    from pxr import Gf, Usd, UsdGeom

    path = tmp_path / "rollout.usdc"
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetTimeCodesPerSecond(40)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(9)
    op = UsdGeom.Xform.Define(stage, "/World/body").AddTranslateOp()
    for t in range(10):
        op.Set(Gf.Vec3d(0.0, 0.0, 0.01 * t), t)
    stage.GetRootLayer().Save()
    r = subprocess.run([sys.executable, "-m", "wgps", "inspect", str(path)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "10 frames at 40 fps (0.25 s)" in r.stdout and "1 animated" in r.stdout
