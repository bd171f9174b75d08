"""Behaviour pinned across refactors: short trajectory-only (analytic and fitted dynamics) and MDGPS
(two objects) runs must reproduce the metrics, results and policy weights recorded in
``tests/fixtures/behaviour.json``.

Warp's CPU kernels and torch's are compiled for the CPU they run on, and AVX2 and AVX-512 round
differently (seen: trajectory costs off in the 16th digit; the MDGPS run's rendered images and its
training can drift further, past any tolerance that would still catch a change: the fitted
trajectory run once differed beyond 5e-2 relative). So the fixture holds one record per CPU class
(:func:`cpu_class`): on a class it has, every number must come back to 1e-9 relative. On another
class there is no record to hold it to, and the test checks what the code guarantees on any machine:
the run gives the same numbers twice (1e-9 relative), with a warning to record the class.

Torch's results depend on its thread count too (seen: the MDGPS run on 1 thread and on 2, iteration 1's
mean cost 1.1e-8 apart, each the same every time), and the training takes one thread per core unless
``OMP_NUM_THREADS`` says otherwise, so the runs here always use 2: the records hold on any number of
cores, and whatever the shell that starts the tests exports.

Re-record only when a change is *meant* to change the numbers, and say so in the commit:
``python tests/test_behaviour.py --record`` (this CPU class; add ``--all-classes-stale`` when the change
makes the other classes' records wrong too: they are dropped).
"""

from __future__ import annotations

import csv
import json
import os
import platform
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
from conftest import numbers_hold

ROOT = Path(__file__).resolve().parent.parent
FIXTURE = ROOT / "tests" / "fixtures" / "behaviour.json"

SHORT = [
    "--sim.horizon",
    "10",
    "--scene.conditions",
    "[[0.0, 0.0, 0.0], [0.04, -0.03, 0.5]]",
    "--algorithm.samples_per_condition",
    "2",
    "--grasp.close_steps",
    "2",
    "--grasp.return_steps",
    "2",
    "--grasp.hold_steps",
    "1",
]
RUNS = {
    "trajopt_analytic": ["--config", "configs/trajopt_cylinder.toml", "--algorithm.iterations", "2", *SHORT],
    "trajopt_fitted": [
        "--config",
        "configs/trajopt_cylinder.toml",
        "--dynamics",
        "fitted",
        "--algorithm.iterations",
        "3",
        "--dynamics.min_samples_per_cluster",
        "5",
        *SHORT,
    ],
    "mdgps_two_objects": [
        "--config",
        "configs/mdgps_cylinder.toml",
        "--algorithm.objects",
        "cylinder,cube",
        "--algorithm.iterations",
        "2",
        "--algorithm.frozen_conv_iterations",
        "1",
        *SHORT,
        "--algorithm.samples_per_condition",
        "2",
        "--algorithm.conditions_per_object",
        "2",
        "--vision.objects",
        "cylinder",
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
        # float32 on every CPU: "auto" trains in bf16 only where the CPU has it natively
        "--vision.precision",
        "fp32",
    ],
}
#: Columns and keys that are wall times or code versions, not behaviour.
NOT_BEHAVIOUR = ("t_", "code", "seconds", "train_seconds", "eval_seconds")


def _behaviour_only(d):
    if isinstance(d, dict):
        return {k: _behaviour_only(v) for k, v in d.items() if not k.startswith(NOT_BEHAVIOUR)}
    return d


#: Torch threads of every run (the records' own).
TORCH_THREADS = 2

#: Relative tolerance on every number, against the record of this CPU class or between two runs.
SAME_CLASS_RTOL = 1e-9


def cpu_class() -> str:
    """The machine and its widest vector unit: the kernels of both libraries are built for it."""
    flags = ""
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        pass
    vector = next((v for v in ("avx512f", "avx2") if f" {v}" in flags), "base")
    return f"{platform.machine()}-{vector}"


def run_and_summarise(name: str, tmp: Path) -> dict:
    out = tmp / name
    args = RUNS[name] + ["--out", str(out), "--workers", "1"]
    if name.startswith("mdgps"):
        args += ["--vision.dir", str(tmp / "vision")]
    env = os.environ | {"OMP_NUM_THREADS": str(TORCH_THREADS)}
    cmd = [sys.executable, "-m", "wgps", "train", *args]
    r = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    with open(out / "metrics.csv") as f:
        rows = [_behaviour_only(row) for row in csv.DictReader(f)]
    summary = {"metrics": rows, "result": _behaviour_only(json.loads((out / "result.json").read_text()))}
    if (out / "policy.pt").is_file():
        import torch

        net = torch.load(out / "policy.pt", weights_only=False)["policy"]["net"]
        # Per tensor: its norm and the norm of its weights times a fixed pattern (catches a permutation).
        summary["policy_norms"] = {
            k: [float(t.double().norm()), float((t.double().flatten() * torch.linspace(-1, 1, t.numel())).sum())]
            for k, t in sorted(net.items())
            if t.is_floating_point()
        }
    return summary


def _same(got: dict, expected: dict, rtol: float) -> bool:
    return all(numbers_hold(got.get(k), expected.get(k), rtol) for k in ("metrics", "result", "policy_norms"))


@pytest.mark.slow
@pytest.mark.parametrize("name", list(RUNS))
def test_behaviour_is_unchanged(name, tmp_path):
    records = json.loads(FIXTURE.read_text())[name]
    cls = cpu_class()
    got = run_and_summarise(name, tmp_path / "first")
    if cls not in records:
        warnings.warn(
            f"{name}: no record for this CPU ({cls}; the fixture has {', '.join(records)}): checked that the run "
            "repeats exactly; record it with python tests/test_behaviour.py --record",
            stacklevel=1,
        )
        again = run_and_summarise(name, tmp_path / "again")
        if not _same(again, got, SAME_CLASS_RTOL) and name.startswith("mdgps"):
            # the rare flake of torch's two-thread kernels (below): two of three runs must agree
            third = run_and_summarise(name, tmp_path / "third")
            assert _same(third, got, SAME_CLASS_RTOL) or _same(third, again, SAME_CLASS_RTOL)
            return
        assert _same(again, got, SAME_CLASS_RTOL), (got, again)
        return
    expected = records[cls]
    if name.startswith("mdgps") and not _same(got, expected, SAME_CLASS_RTOL):
        # Seen once in nine runs, in the old code and the new alike: an MDGPS metric off in its ninth
        # digit (torch's two-thread CPU kernels). A changed behaviour fails twice; a rare flake does not.
        warnings.warn(f"{name}: differed from the fixture once; measuring again", stacklevel=1)
        got = run_and_summarise(name, tmp_path / "again")
    assert numbers_hold(got["metrics"], expected["metrics"], SAME_CLASS_RTOL), (got["metrics"], expected["metrics"])
    assert numbers_hold(got["result"], expected["result"], SAME_CLASS_RTOL), (got["result"], expected["result"])
    assert numbers_hold(got.get("policy_norms"), expected.get("policy_norms"), SAME_CLASS_RTOL)


if __name__ == "__main__":
    import tempfile

    if "--record" not in sys.argv:
        sys.exit("usage: python tests/test_behaviour.py --record [--all-classes-stale] [RUN ...]")
    names = [a for a in sys.argv[1:] if not a.startswith("--")] or list(RUNS)
    records = json.loads(FIXTURE.read_text()) if FIXTURE.is_file() else {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            kept = {} if "--all-classes-stale" in sys.argv else records.get(name, {})
            records[name] = kept | {cpu_class(): run_and_summarise(name, Path(tmp))}
    FIXTURE.write_text(json.dumps(records, indent=1) + "\n")
    print(f"recorded {', '.join(names)} for {cpu_class()} in {FIXTURE}")
