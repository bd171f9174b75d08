"""Behaviour pinned across refactors: short trajectory-only (analytic and fitted dynamics) and MDGPS
(two objects) runs must reproduce, bit for bit, the metrics, results and policy weights recorded in
``tests/fixtures/behaviour.json``.

Re-record only when a change is *meant* to change the numbers, and say so in the commit:
``python tests/test_behaviour.py --record``.
"""

from __future__ import annotations

import csv
import hashlib
import json
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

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


def _holds(got, expected) -> bool:
    """Every value in ``expected`` is in ``got``, equal (new keys in ``got`` are allowed)."""
    if isinstance(expected, dict):
        return isinstance(got, dict) and all(k in got and _holds(got[k], v) for k, v in expected.items())
    return got == expected


def run_and_summarise(name: str, tmp: Path) -> dict:
    out = tmp / name
    args = RUNS[name] + ["--out", str(out), "--workers", "1"]
    if name.startswith("mdgps"):
        args += ["--vision.dir", str(tmp / "vision")]
    r = subprocess.run([sys.executable, "-m", "wgps.train", *args], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    with open(out / "metrics.csv") as f:
        rows = [_behaviour_only(row) for row in csv.DictReader(f)]
    summary = {"metrics": rows, "result": _behaviour_only(json.loads((out / "result.json").read_text()))}
    if (out / "policy.pt").is_file():
        import torch

        net = torch.load(out / "policy.pt", weights_only=False)["policy"]["net"]
        h = hashlib.sha256()
        for k in sorted(net):
            h.update(k.encode() + net[k].numpy().tobytes())
        summary["policy_sha256"] = h.hexdigest()
    return summary


@pytest.mark.slow
@pytest.mark.parametrize("name", list(RUNS))
def test_behaviour_is_unchanged(name, tmp_path):
    expected = json.loads(FIXTURE.read_text())[name]
    got = run_and_summarise(name, tmp_path)
    if name.startswith("mdgps") and got["metrics"] != expected["metrics"]:
        # Seen once in nine runs, in the old code and the new alike: an MDGPS metric off in its ninth
        # digit (torch's two-thread CPU kernels). A changed behaviour fails twice; a rare flake does not.
        warnings.warn(f"{name}: metrics differed from the fixture once; measuring again", stacklevel=1)
        got = run_and_summarise(name, tmp_path / "again")
    assert got["metrics"] == expected["metrics"]
    assert _holds(got["result"], expected["result"]), (got["result"], expected["result"])
    assert got.get("policy_sha256") == expected.get("policy_sha256")


if __name__ == "__main__":
    import tempfile

    if "--record" not in sys.argv:
        sys.exit("usage: python tests/test_behaviour.py --record")
    with tempfile.TemporaryDirectory() as tmp:
        record = {name: run_and_summarise(name, Path(tmp)) for name in RUNS}
    FIXTURE.write_text(json.dumps(record, indent=1) + "\n")
    print(f"recorded {FIXTURE}")
