"""The evaluation's splits and the random streams by purpose: dev and test draw other placements, the dev
split refuses the sealed test objects wherever they are copied, and no two purposes share draws."""

from __future__ import annotations

import shutil
import subprocess
import sys

import numpy as np
import pytest

from wgps.config import PROJECT_ROOT
from wgps.errors import WgpsError
from wgps.evaluate.splits import COLOURS, PLACEMENTS, POSE_ERRORS, SPLITS
from wgps.scene.parts import expand_objects
from wgps.seeds import PURPOSES, generator, seed_key, stream
from wgps.world import random_conditions


def test_streams_of_different_purposes_share_no_draws():
    draws = {p: stream(0, p, 0).uniform(size=1000) for p in PURPOSES}
    draws["unkeyed"] = np.random.default_rng(0).uniform(size=1000)  # what the evaluation drew from before
    names = list(draws)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            assert not np.isin(draws[a], draws[b]).any(), (a, b)
    # the same seed, purpose and key: the same draws; another key or seed: others
    assert np.array_equal(stream(0, "dev", 0).uniform(size=5), stream(0, "dev", 0).uniform(size=5))
    assert not np.array_equal(stream(0, "dev", 0).uniform(size=5), stream(0, "dev", 1).uniform(size=5))
    assert not np.array_equal(stream(0, "dev", 0).uniform(size=5), stream(1, "dev", 0).uniform(size=5))
    # a job carries the words; the worker's generator is the stream's
    words = seed_key(3, "training", 3, 1, 0)
    assert words == (3, PURPOSES["training"], 3, 1, 0)
    assert np.array_equal(generator(words).uniform(size=5), stream(3, "training", 3, 1, 0).uniform(size=5))
    with pytest.raises(ValueError) as err:
        seed_key(0, "tuning")
    assert str(err.value) == "unknown random-stream purpose 'tuning' (one of training, vision, dev, test)"


def test_dev_and_test_place_the_trials_apart():
    dev, test = SPLITS["dev"], SPLITS["test"]
    a = random_conditions(20, 0.05, dev.placements_rng(0))
    b = random_conditions(20, 0.05, test.placements_rng(0))
    old = random_conditions(20, 0.05, np.random.default_rng(0))  # the placements every earlier result used
    assert not np.isin(a, b).any() and not np.isin(a, old).any() and not np.isin(b, old).any()
    assert np.array_equal(a, random_conditions(20, 0.05, dev.placements_rng(0)))
    # placements, colours and each offset's pose errors from streams of their own: the split's purpose and
    # its documented keys (0.1 mm apart)
    draws = {
        "placements": (dev.placements_rng(0), stream(0, "dev", PLACEMENTS)),
        "colours": (dev.colours_rng(0), stream(0, "dev", COLOURS)),
        "1 cm": (dev.pose_error_rng(0, 0.01), stream(0, "dev", POSE_ERRORS, 100)),
        "3 cm": (dev.pose_error_rng(0, 0.03), stream(0, "dev", POSE_ERRORS, 300)),
        "3.04 cm": (dev.pose_error_rng(0, 0.0304), stream(0, "dev", POSE_ERRORS, 304)),
    }
    got = {}
    for name, (rng, expected) in draws.items():
        got[name] = rng.uniform(size=5)
        assert np.array_equal(got[name], expected.uniform(size=5)), name
    names = list(got)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            assert not np.isin(got[a], got[b]).any(), (a, b)


def test_dev_refuses_the_sealed_test_objects_wherever_they_are(tmp_path):
    dev, test = SPLITS["dev"], SPLITS["test"]
    part = expand_objects(["parts-test"])[0]
    for sealed in ("nut", "duck", "mechanical_part", part, part.replace(".usda", ".stl")):
        with pytest.raises(WgpsError, match="test-split object"):
            dev.check(["cylinder", sealed])
        test.check(["cylinder", sealed])  # the test split takes them
    copy = tmp_path / "my_part.stl"  # a sealed part under another name is still sealed
    shutil.copy(part.replace(".usda", ".stl"), copy)
    with pytest.raises(WgpsError, match="my_part.stl: a test-split object"):
        dev.check([str(copy)])
    # the dev split's own objects, and a user's mesh, pass
    dev.check(["cylinder", "cube", "sphere", *expand_objects(["parts-dev"]), str(tmp_path / "not_yet_there.stl")])
    assert len(expand_objects(["parts-dev"])) == 49


def test_evaluate_on_dev_refuses_a_test_object_in_one_line(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "wgps", "evaluate", "--objects", "cube,nut", "--out", str(tmp_path)],
        cwd=PROJECT_ROOT,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines() == [
        "error: nut: a test-split object, sealed for the study (wgps study); tune on the dev split (parts-dev, "
        "cylinder, cube, sphere), or evaluate it with --split test"
    ]
