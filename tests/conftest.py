"""Shared fixtures and helpers. The cylinder world is built once per session: building compiles Warp
kernels (cached in ~/.cache/warp after the first run) and reads Baxter's meshes.

Tests marked ``slow`` build worlds and run grasps or training runs; ``python -m pytest -m "not slow"``
is the quick loop.

No environment variable is set here: the only ones the code reads are the fault-injection hooks of
:mod:`wgps.files` (``WGPS_KILL_AT``, ``WGPS_KILL_ONCE``, ``WGPS_FAIL_WRITE``), which the tests that use them
pass to their own subprocesses. The commands silence Warp unless given ``--verbose``; in-process, Warp is silenced
directly below.

The property tests (hypothesis) draw new examples on every run, except where ``CI`` is set (to any
value): there the ``ci`` profile derandomises them (the same examples each run, so a CI failure is one a
rerun repeats) and keeps no example database. A failure seen locally prints its ``@example`` to pin it.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
import warp as wp
from hypothesis import HealthCheck, settings

wp.config.quiet = True
wp.config.log_level = wp.LOG_WARNING

# Hypothesis's own "ci" profile, spelled out: recent versions register and load it by themselves where CI is set
# (to any value), older ones (pyproject allows >= 6.100) have none.
settings.register_profile(
    "ci",
    derandomize=True,
    database=None,
    deadline=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
if "CI" in os.environ:
    settings.load_profile("ci")


def _number(v):
    if isinstance(v, bool):
        return None
    if isinstance(v, int | float):
        return float(v)
    if isinstance(v, str):
        try:
            return float(v)
        except ValueError:
            return None
    return None


def numbers_hold(got, expected, rtol: float) -> bool:
    """Every value in ``expected`` is in ``got``: numbers (also as CSV strings) within ``rtol`` relative,
    anything else equal (new keys in ``got`` are allowed)."""
    if isinstance(expected, dict):
        return isinstance(got, dict) and all(k in got and numbers_hold(got[k], v, rtol) for k, v in expected.items())
    if isinstance(expected, list):
        same_length = isinstance(got, list) and len(got) == len(expected)
        return same_length and all(numbers_hold(g, e, rtol) for g, e in zip(got, expected))
    a, b = _number(got), _number(expected)
    if a is not None and b is not None and not (isinstance(expected, int) and isinstance(got, int)):
        return a == b or (math.isfinite(a) and math.isfinite(b) and math.isclose(a, b, rel_tol=rtol, abs_tol=1e-12))
    return got == expected


def make_world(num_worlds: int = 1, *overrides: str):
    from wgps.config import WorldConfig, load_config
    from wgps.world import World

    return World(load_config(WorldConfig, None, list(overrides)), num_worlds=num_worlds)


@pytest.fixture(scope="session")
def cylinder_world():
    """One world with the default scene (cylinder); tests reset it before use."""
    return make_world(1)


@pytest.fixture
def one_torch_thread():
    """Torch on one thread for the test: its nets here are tiny, and on a few shared cores intra-op threads
    contend (measured: 150 S-step iterations take 21 s on 2 busy cores against 1 s on one thread)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def linear_problem(T=8, dX=4, dU=2, seed=0):
    """A time-invariant linear system with a quadratic cost: (A, B, Q, R, TrajInfo)."""
    from wgps.dynamics.base import LinearDynamics
    from wgps.trajopt import TrajInfo

    rng = np.random.default_rng(seed)
    A = np.eye(dX) + 0.1 * rng.normal(size=(dX, dX))
    B = 0.3 * rng.normal(size=(dX, dU))
    Q = np.diag(rng.uniform(0.5, 2.0, dX))
    R = np.diag(rng.uniform(0.1, 1.0, dU))
    Fm = np.tile(np.concatenate([A, B], axis=1), (T, 1, 1))
    dyn = LinearDynamics(Fm, np.zeros((T, dX)), np.tile(1e-4 * np.eye(dX), (T, 1, 1)))
    Cm = np.tile(np.block([[Q, np.zeros((dX, dU))], [np.zeros((dU, dX)), R]]), (T, 1, 1))
    info = TrajInfo(dyn, Cm, np.zeros((T, dX + dU)), np.zeros(T), rng.normal(size=dX), 1e-3 * np.eye(dX))
    return A, B, Q, R, info


#: A training run of seconds: trajectory optimisation on the cylinder, 10 steps, one condition.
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


def tiny_mdgps(vision_dir) -> list[str]:
    """A tiny MDGPS run on the cylinder, its vision net trained (or found) in ``vision_dir``."""
    return [
        "--config",
        "configs/mdgps_cylinder.toml",
        "--sim.horizon",
        "10",
        "--algorithm.objects",
        "cylinder",
        "--algorithm.conditions_per_object",
        "1",  # one random placement per iteration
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
        "--vision.objects",
        "cylinder",
        "--vision.dir",
        str(vision_dir),
        "--grasp.close_steps",
        "2",
        "--grasp.return_steps",
        "2",
        "--grasp.hold_steps",
        "1",
    ]


def run_behaviour(out):
    """A run folder's behaviour: metrics.csv and result.json without wall times and code versions, the
    final controllers' bytes and the RNG state."""
    import csv
    import json
    import pickle

    with open(out / "metrics.csv") as f:
        rows = [{k: v for k, v in r.items() if not k.startswith("t_") and k != "code"} for r in csv.DictReader(f)]
    result = json.loads((out / "result.json").read_text())
    result = {k: v for k, v in result.items() if not k.endswith("seconds") and k != "code"}
    with open(out / "checkpoint.pkl", "rb") as f:
        state = pickle.load(f)["algorithm"]
    return rows, result, np.concatenate([state["K"].ravel(), state["k"].ravel()]).tobytes(), state["rng"]
