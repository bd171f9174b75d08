"""Evaluation: trials judge grasps, the cell cache and its keys, and wgps evaluate on a tiny setup
(the success table, robustness files, clear errors)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest
from conftest import make_world

from wgps.config import PROJECT_ROOT, WorldConfig, load_config
from wgps.controller import Controller
from wgps.errors import WgpsError
from wgps.evaluate import cache as cells
from wgps.evaluate.cache import BLANKED, GIVEN_POSE, CellCache, ObjectTrials
from wgps.evaluate.reports import wilson

WGPS = [sys.executable, "-m", "wgps"]
TINY = ["--sim.horizon", "8", "--grasp.close_steps", "2", "--grasp.return_steps", "2", "--grasp.hold_steps", "1"]


def evaluate(*args, env=None):
    """``wgps evaluate`` with ``args`` (one worker, in-process, unless ``args`` say; ``env``: added variables)."""
    import os

    workers = [] if "--workers" in args else ["--workers", "1"]
    return subprocess.run(
        [sys.executable, "-m", "wgps", "evaluate", *workers, *args],
        cwd=PROJECT_ROOT,
        capture_output=True,
        text=True,
        env={**os.environ, **(env or {})},
    )


def test_wilson_interval():
    lo, hi = wilson(8, 10)
    assert lo == pytest.approx(0.490, abs=1e-3) and hi == pytest.approx(0.943, abs=1e-3)
    assert wilson(0, 5)[0] == 0.0 and wilson(5, 5)[1] == 1.0


def test_paired_trials_tool_pairs_trials_and_tests_the_discordant_ones(tmp_path):
    """wgps paired pairs two evaluations by (object, trial) at one pose error and gives the
    exact sign test: 10 gained and 0 lost is p = 2 / 2**10."""
    header = "variant,object,pose_error_m,trial,success\n"
    before = header + "".join(f"a,cyl,,{i},{i >= 10}\n" for i in range(20)) + "a,cyl,0.03,0,False\n"
    after = header + "".join(f"b,cyl,,{i},True\n" for i in range(20)) + "b,cyl,0.03,0,True\n"
    (tmp_path / "before.csv").write_text(before)
    (tmp_path / "after.csv").write_text(after)
    r = subprocess.run(
        [*WGPS, "paired", str(tmp_path / "before.csv"), str(tmp_path / "after.csv")],
        cwd=PROJECT_ROOT,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert "| cyl | 10/20 | 20/20 | 10 | 0 |" in r.stdout
    assert "over 10 discordant pairs: p = 0.00195" in r.stdout
    r = subprocess.run(
        [*WGPS, "paired", str(tmp_path / "before.csv"), str(tmp_path / "nowhere.csv")],
        cwd=PROJECT_ROOT,
        capture_output=True,
        text=True,
    )
    assert r.returncode != 0 and "no trials file at" in r.stderr and "Traceback" not in r.stderr
    # Two pairs pooled (seeds 0 and 1 in one file each, picked by #variant): each pair's trial i meets only
    # its own partner, so 10 + 20 gained of 40 is not confused with any one pair's counts.
    seeds = header + "".join(f"s{s},cyl,,{i},{s == 0 and i >= 10}\n" for s in (0, 1) for i in range(20))
    (tmp_path / "seeds.csv").write_text(seeds)
    b, a = tmp_path / "seeds.csv", tmp_path / "after.csv"
    r = subprocess.run(
        [*WGPS, "paired", f"{b}#s0", str(a), f"{b}#s1", str(a)],
        cwd=PROJECT_ROOT,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert "| cyl | 10/40 | 40/40 | 30 | 0 |" in r.stdout
    assert f"| {b}#s1 -> {a} | 0/20 | 20/20 | 20 | 0 |" in r.stdout
    assert "over 30 discordant pairs" in r.stdout
    r = subprocess.run(
        [*WGPS, "paired", str(b), str(a), str(b)],
        cwd=PROJECT_ROOT,
        capture_output=True,
        text=True,
    )
    assert r.returncode != 0 and "even number" in r.stderr and "Traceback" not in r.stderr


def test_robust_objects_match_the_objects_by_file(monkeypatch):
    """A part of a set given by its path matches the set's entry for it (however it is spelt); another is one line."""
    from wgps.errors import WgpsError
    from wgps.evaluate.options import among_objects, object_list

    objects = object_list("cylinder,parts-dev")
    nut = next(o for o in objects if o.endswith("dev_nut_0.usda"))
    monkeypatch.chdir(PROJECT_ROOT / "scenes")
    assert among_objects("cylinder,parts/dev/dev_nut_0.usda", objects) == ["cylinder", nut]
    assert among_objects(nut, objects) == [nut]
    with pytest.raises(WgpsError, match=r"^--robust-objects 'nut', 'parts/test/test_nut_0.usda': not among --objects$"):
        among_objects("nut,parts/test/test_nut_0.usda", objects)


def test_pose_errors_have_the_offset_and_no_leaning_direction():
    from wgps.evaluate.options import pose_errors

    for n in (1, 7, 20):
        e = pose_errors(n, 0.03, np.random.default_rng(n))
        np.testing.assert_allclose(np.linalg.norm(e, axis=1), 0.03)
        np.testing.assert_array_equal(e[:, 2], 0.0)
        if n > 2:  # evenly spaced directions sum to nothing
            np.testing.assert_allclose(e.sum(axis=0), 0.0, atol=1e-12)
    a, b = pose_errors(20, 0.03, np.random.default_rng(0)), pose_errors(20, 0.03, np.random.default_rng(1))
    assert not np.allclose(a, b)  # the start angle and the order are drawn


def test_paired_trials_tool_compares_a_column_trial_by_trial(tmp_path):
    """--column: per-trial numbers paired by trial. After = before + 1 cm on trials 0-3 and - 1 cm on
    trial 4 (an empty cell is left out): mean difference 0.6 cm, 4 larger, 1 smaller."""
    header = "variant,object,pose_error_m,trial,success,reach_xy_cm\n"
    rows = "".join(f"a,cyl,0.03,{i},False,{i}\n" for i in range(5)) + "a,cyl,0.03,5,False,\n"
    rows += "".join(f"b,cyl,0.03,{i},True,{i + (1 if i < 4 else -1)}\n" for i in range(6))
    (tmp_path / "t.csv").write_text(header + rows)
    run = [*WGPS, "paired", f"{tmp_path / 't.csv'}#a", f"{tmp_path / 't.csv'}#b"]
    r = subprocess.run(
        [*run, "--pose-error", "0.03", "--column", "reach_xy_cm"], cwd=PROJECT_ROOT, capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr[-2000:]
    # sd of (1, 1, 1, 1, -1) is 0.894: half-width 1.96 * 0.894 / sqrt(5) = 0.78
    assert "| cyl | 5 | 2.00 | 2.60 | +0.60 [-0.18, +1.38] | 4 | 1 |" in r.stdout
    assert "over 5 pairs that differ: p = 0.375" in r.stdout
    r = subprocess.run([*run, "--column", "lift"], cwd=PROJECT_ROOT, capture_output=True, text=True)
    assert r.returncode != 0 and "no column 'lift'" in r.stderr and "Traceback" not in r.stderr


# -- the cell cache ----------------------------------------------------------------------------------


def _trial(success: bool, reason: str = "held") -> dict:
    reach = {"reach_xy_cm": 0.2, "reach_closing_cm": 0.12, "reach_lateral_cm": 0.16, "reach_z_cm": 0.1}
    return {"success": success, "reason": reason, "final_eef_cm": 0.5, **reach}


def test_cell_cache_round_trip(tmp_path):
    path = tmp_path / "cells.json"
    cache = CellCache(path)
    assert cache.get("k1") is None and cache.reused == 0
    trials = [_trial(True), _trial(False, "missed"), _trial(True)]
    cache.put("k1", {"variant": "v", "offset_m": None}, trials)
    assert cache.get("k1") == trials and cache.reused == 1 and cache.measured == 1
    # Written at once: a new cache on the same file has the cell, with its description.
    again = CellCache(path)
    assert again.get("k1") == trials
    assert json.loads(path.read_text())["k1"] == {"variant": "v", "offset_m": None, "trials": trials}
    # a cell written by an older version (success only, no diagnostics) is measured again
    again.cells["old"] = {"success": [True]}
    assert again.get("old") is None
    del again.cells["old"]
    again.put("k2", {}, [_trial(False, "slipped")] * 2)
    assert set(CellCache(path).cells) == {"k1", "k2"}
    # fresh: the file's cells are ignored (and overwritten by the next put).
    fresh = CellCache(path, fresh=True)
    assert fresh.get("k1") is None
    fresh.put("k3", {}, [_trial(True)])
    assert set(CellCache(path).cells) == {"k3"}


@pytest.mark.parametrize(
    "damage, says",
    [
        ('{"k1": {"success": [tr', "is damaged"),
        ("", "is damaged"),
        ("\x00\xff garbage", "is damaged"),
        ('["a", "list"]', "is not a wgps cell cache"),
        ('{"k1": 3}', "is not a wgps cell cache"),
    ],
)
def test_a_damaged_or_foreign_cell_cache_is_named_and_kept(tmp_path, damage, says):
    """Never overwritten (its cells may be all that is left of a long evaluation): one line naming the
    file and the way out, which works."""
    path = tmp_path / "cells.json"
    path.write_bytes(damage.encode("latin-1"))
    with pytest.raises(WgpsError, match=says) as err:
        CellCache(path)
    assert str(path) in str(err.value) and "--fresh" in str(err.value) and "\n" not in str(err.value)
    assert path.read_bytes() == damage.encode("latin-1")
    cache = CellCache(path, fresh=True)  # the way out the message names
    cache.put("k1", {}, [_trial(True)])
    assert CellCache(path).get("k1") == [_trial(True)]


class _SpyCache(CellCache):
    """A cache that has every cell (so no World is built) and remembers the keys asked for."""

    def __init__(self):
        super().__init__(Path("/nonexistent/cells.json"))
        self.keys = []

    def get(self, key):
        self.keys.append(key)
        return [_trial(True), _trial(False, "missed")]

    def put(self, key, description, trials):
        raise AssertionError("measured although every cell is cached")


def _key(cfg=None, name="policy", digest="abc", offset=None, settings=None, obj=None, recoloured=False):
    cfg = cfg or load_config(WorldConfig)
    if obj is not None:
        cfg = load_config(WorldConfig, None, [f"scene.object={obj}"])
    return _cell_key(cfg, name, digest, offset, settings, recoloured)


def _cell_key(cfg, name="policy", digest="abc", offset=None, settings=None, recoloured=False):
    cache = _SpyCache()
    trials = ObjectTrials(cfg, np.zeros((2, 3)), cache, settings or {"trials": 2, "seed": 0})
    key = trials.cell_key(name, digest, offset, recoloured)
    got = trials.cached(key)
    assert [t["success"] for t in got] == [True, False] and cache.keys == [key]
    return key


def test_cell_keys_follow_what_the_outcome_depends_on(tmp_path):
    base = _key()
    assert _key() == base  # deterministic
    assert _key(name="renamed copy") == base  # the digest says what the variant is, not its name
    different = {
        "policy digest": _key(digest="abd"),
        "offset": _key(offset=0.03),
        "another offset": _key(offset=0.01),
        "blanked image": _key(name=f"policy {BLANKED}"),
        "image at the given pose": _key(name=f"policy {GIVEN_POSE}"),
        "random colours": _key(recoloured=True),
        "trial settings": _key(settings={"trials": 2, "seed": 1}),
        "world config": _key(load_config(WorldConfig, None, ["grasp.min_lift=0.04"])),
        "object": _key(obj="cube"),
    }
    keys = [base, *different.values()]
    assert len(set(keys)) == len(keys), different
    # Settings that do not touch a trial's world leave the key alone.
    assert _key(load_config(WorldConfig, None, ["trajopt.kl_step=0.5"])) == base


def test_a_cell_is_kept_with_its_trials_and_what_it_is(tmp_path):
    """store() keeps a cell's trials and description in cells.json; a later evaluation reads them back,
    and the counters say what was measured and what reused."""
    cfg = load_config(WorldConfig, None, ["scene.object=cube"])
    settings = {"trials": 2, "seed": 0, "split": "dev", "spread_m": 0.05}
    path = tmp_path / "cells.json"
    cache = CellCache(path)
    trials = ObjectTrials(cfg, np.zeros((2, 3)), cache, settings)
    key = trials.cell_key("policy", "abc", 0.03)
    assert trials.cached(key) is None and cache.reused == 0
    got = [{"success": True, "reason": "held"}, {"success": False, "reason": "missed"}]
    trials.store(key, "policy", 0.03, got)
    trials.store(trials.cell_key("planner", "planner", None), "planner", None, got[:1])
    assert cache.measured == 2
    again = CellCache(path)
    assert again.get(key) == got and again.get(key) == got and again.reused == 2 and again.measured == 0
    stored = json.loads(path.read_text())[key]
    assert stored == {"variant": "policy", "object": "cube", "offset_m": 0.03, **settings, "trials": got}
    assert CellCache(path, fresh=True).get(key) is None


def test_a_key_does_not_depend_on_the_order_of_the_settings():
    settings = {"trials": 2, "seed": 0, "split": "dev"}
    assert _key(settings=settings) == _key(settings=dict(reversed(settings.items())))


def test_a_stage_that_names_no_file_is_keyed_by_its_name():
    import dataclasses

    cfg = load_config(WorldConfig)
    missing = dataclasses.replace(cfg, scene=dataclasses.replace(cfg.scene, stage="no/such/stage.usda"))
    assert cells._stage_digest(missing) == "no/such/stage.usda"
    assert cells._stage_digest(cfg) == cells.usd_digest(PROJECT_ROOT / cfg.scene.stage)


def test_an_edited_mesh_file_is_measured_again(tmp_path):
    import trimesh

    mesh = tmp_path / "part.stl"
    trimesh.creation.box(extents=(0.03, 0.04, 0.05)).export(mesh)
    before = _key(obj=str(mesh))
    assert _key(obj=str(mesh)) == before
    trimesh.creation.box(extents=(0.03, 0.04, 0.06)).export(mesh)  # same path, another object
    assert _key(obj=str(mesh)) != before


def test_the_code_version_keys_a_cell(monkeypatch):
    base = _key(obj="cylinder")
    monkeypatch.setattr(cells, "code_version", lambda: "0000000")
    other = _key(obj="cylinder")
    monkeypatch.setattr(cells, "code_version", lambda: "0000000-dirty")
    dirty = _key(obj="cylinder")
    assert len({base, other, dirty}) == 3
    monkeypatch.undo()
    assert _key(obj="cylinder") == base


@pytest.mark.parametrize("library", ["warp-lang", "newton", "mujoco", "torch"])
def test_each_library_version_keys_a_cell(monkeypatch, library):
    """warp, newton, mujoco and torch: another installed version of any one measures every cell again."""
    assert cells.library_versions()[library] == metadata.version(library)
    base = _key(obj="cylinder")
    real = metadata.version
    monkeypatch.setattr(cells.metadata, "version", lambda name: "0.0.1" if name == library else real(name))
    assert cells.library_versions()[library] == "0.0.1"
    assert _key(obj="cylinder") != base
    monkeypatch.undo()
    assert _key(obj="cylinder") == base


def test_a_missing_library_keys_as_not_installed(monkeypatch):
    def version(name):
        raise metadata.PackageNotFoundError(name)

    monkeypatch.setattr(cells.metadata, "version", version)
    assert set(cells.library_versions().values()) == {"not installed"}


def test_a_catalogue_object_is_keyed_by_its_files_content(monkeypatch, tmp_path):
    """``cylinder`` is the content of scenes/objects/cylinder.usda, not its name: an edited file (same name,
    same path) is measured again, the same bytes give the same key."""
    for f in cells.objects.OBJECTS_DIR.glob("*.usda"):
        (tmp_path / f.name).write_bytes(f.read_bytes())
    monkeypatch.setattr(cells.objects, "OBJECTS_DIR", tmp_path)
    cylinder = tmp_path / "cylinder.usda"
    text = cylinder.read_text()
    assert cells.object_files("cylinder") == [cylinder]
    base = _key(obj="cylinder")
    assert _key(obj="cylinder") == base
    cylinder.write_text(text.replace("float physics:mass = 0.1", "float physics:mass = 0.2"))
    heavier = _key(obj="cylinder")
    assert heavier != base
    cylinder.write_text(text)
    assert _key(obj="cylinder") == base
    # by content, not by path: the catalogue name and the file's path are the same object
    assert cells.object_digest("cylinder") == cells.object_digest(str(cylinder))


def test_a_part_of_a_set_and_what_a_usd_file_references_are_keyed_by_content(tmp_path):
    from wgps.scene.parts import expand_objects

    part = Path(expand_objects(["parts-test"])[0])
    assert cells.object_files(str(part)) == [part]
    copy = tmp_path / part.name
    copy.write_bytes(part.read_bytes())
    assert cells.object_digest(str(copy)) == cells.object_digest(str(part))  # the content, not the path
    base = _key(obj=str(copy))
    copy.write_bytes(part.read_bytes().replace(b"physics:mass = ", b"physics:mass = 1"))
    assert copy.read_bytes() != part.read_bytes() and _key(obj=str(copy)) != base
    # a USD object file that references another layer: an edit of the referenced layer is another object
    inner = tmp_path / "inner.usda"
    inner.write_text('#usda 1.0\n\ndef Xform "Object"\n{\n    float physics:mass = 0.1\n}\n')
    outer = tmp_path / "outer.usda"
    outer.write_text(
        '#usda 1.0\n(\n    defaultPrim = "Object"\n)\n\n'
        'def "Object" (\n    prepend references = @./inner.usda@\n)\n{\n}\n'
    )
    before = cells.object_digest(str(outer))
    inner.write_text(inner.read_text().replace("0.1", "0.3"))
    assert cells.object_digest(str(outer)) != before
    # ...moved with what it references, the same object; a reference to no file keys by its text
    moved = tmp_path / "moved"
    moved.mkdir()
    for f in (inner, outer):
        (moved / f.name).write_bytes(f.read_bytes())
    assert cells.object_digest(str(moved / "outer.usda")) == cells.object_digest(str(outer))
    (moved / "inner.usda").unlink()
    lost = cells.object_digest(str(moved / "outer.usda"))
    assert lost != cells.object_digest(str(outer))
    (moved / "outer.usda").write_text(outer.read_text().replace("./inner.usda", "./other.usda"))
    assert cells.object_digest(str(moved / "outer.usda")) != lost


def test_a_gltf_object_is_keyed_with_its_buffers(tmp_path):
    """A .gltf's geometry lives in its buffer files: editing one is another object; an embedded (data:)
    buffer is in the file itself. A .glb or .stl keys by its bytes alone."""
    (tmp_path / "mesh.bin").write_bytes(b"\x00" * 64)
    gltf = tmp_path / "part.gltf"
    gltf.write_text(json.dumps({"asset": {"version": "2.0"}, "buffers": [{"uri": "mesh.bin", "byteLength": 64}]}))
    base = cells.object_digest(str(gltf))
    assert cells._gltf_buffers(gltf) == [tmp_path / "mesh.bin"]
    (tmp_path / "mesh.bin").write_bytes(b"\x01" * 64)
    assert cells.object_digest(str(gltf)) != base
    embedded = tmp_path / "embedded.gltf"
    embedded.write_text(json.dumps({"buffers": [{"uri": "data:application/octet-stream;base64,AAAA"}, "x", {}]}))
    assert cells._gltf_buffers(embedded) == []
    assert cells._gltf_buffers(tmp_path / "nothing.gltf") == [] and cells._gltf_buffers(tmp_path / "mesh.bin") == []
    bare = tmp_path / "bare.gltf"  # no buffers at all, or a buffer without a file
    bare.write_text(json.dumps({"asset": {"version": "2.0"}}))
    assert cells._gltf_buffers(bare) == [] and cells.object_digest(str(bare)) != base
    bare.write_text(json.dumps({"buffers": [{"byteLength": 4}]}))
    assert cells._gltf_buffers(bare) == []
    # the same bytes under another suffix are not read as glTF: the buffer's edit does not reach them
    stl = tmp_path / "part.stl"
    stl.write_bytes(gltf.read_bytes())
    before = cells.object_digest(str(stl))
    (tmp_path / "mesh.bin").write_bytes(b"\x02" * 64)
    assert cells.object_digest(str(stl)) == before and cells.object_digest(str(gltf)) != base
    upper = tmp_path / "PART.GLTF"  # the suffix in any case
    upper.write_bytes(gltf.read_bytes())
    before = cells.object_digest(str(upper))
    (tmp_path / "mesh.bin").write_bytes(b"\x03" * 64)
    assert cells.object_digest(str(upper)) != before


def test_the_stage_file_is_keyed_by_content(tmp_path):
    stage = tmp_path / "task.usda"
    text = (PROJECT_ROOT / "scenes" / "task.usda").read_text()
    stage.write_text(text)
    cfg = load_config(WorldConfig, None, [f"scene.stage={stage}", "scene.object=cylinder"])
    base = _cell_key(cfg)
    assert _cell_key(cfg) == base
    stage.write_text(text + "\n")
    assert _cell_key(cfg) != base


def test_a_policy_file_is_keyed_by_its_content(tmp_path):
    """A cell's variant digest is the policy file's content (wgps evaluate: file_digest(policy.pt))."""
    a, b = tmp_path / "a.pt", tmp_path / "b.pt"
    a.write_bytes(b"weights 1")
    b.write_bytes(b"weights 1")
    base = _key(digest=cells.file_digest(a))
    assert _key(digest=cells.file_digest(b)) == base  # a copy elsewhere is the same policy
    b.write_bytes(b"weights 2")
    assert _key(digest=cells.file_digest(b)) != base


def test_an_old_cells_file_is_read_and_its_cells_measured_again(tmp_path):
    """A cells.json written under the key before the stage, the object's content and the library
    versions entered it loads as it is; its cell matches no key now, so the cell is measured again, and
    the old cell stays in the file beside the new one."""
    cfg = load_config(WorldConfig, None, ["scene.object=cylinder"])
    settings = {"trials": 2, "seed": 0}
    old_key = cells._digest(
        (cells._world_digest(cfg), "cylinder", settings, cells.code_version()), "abc", "as seen", None
    )
    path = tmp_path / "cells.json"
    path.write_text(json.dumps({old_key: {"variant": "policy", "trials": [_trial(True)] * 2}}))
    store = CellCache(path)
    assert store.get(old_key) == [_trial(True)] * 2  # readable
    trials = ObjectTrials(cfg, np.zeros((2, 3)), store, settings)
    key = trials.cell_key("policy", "abc", None)
    assert key != old_key and trials.cached(key) is None
    trials.store(key, "policy", None, [_trial(False, "missed")] * 2)
    assert set(json.loads(path.read_text())) == {old_key, key}


# -- trials -------------------------------------------------------------------------------------------


class _PerWorld(Controller):
    """world 0: the open-loop planner to the grasping posture; world 1: a PD hold of the start pose."""

    def __init__(self, planner, hold):
        self.planner, self.hold = planner, hold

    @property
    def horizon(self):
        return self.hold.horizon

    def begin(self, world):
        self.planner.begin(world)

    def act(self, x, t, noise=None, image=None):
        return np.stack([self.planner.act(x, t)[0], self.hold.act(x, t)[1]])


@pytest.mark.slow
def test_a_job_draws_its_objects_in_its_colours_and_the_next_in_their_own():
    """Job.colours reach the images a worker renders, world by world (NaN: the object's own colour), and a
    later job without colours on the same worker's World sees every object in its own colour again."""
    from wgps.evaluate.baselines import OpenLoopPlanner
    from wgps.workers import Job, Worker

    short = ["sim.horizon=3", "grasp.close_steps=2", "grasp.return_steps=2", "grasp.hold_steps=1"]
    worker = Worker(load_config(WorldConfig, None, short))

    def images(colours):
        job = Job("cylinder", np.zeros((2, 3)), np.zeros(2, dtype=int), OpenLoopPlanner(), (0,), noisy=False)
        job.colours, job.render = colours, True
        return worker.run(job).trials.samples.obs_image  # [2, T, 150, 150, 3]

    own = images(None)
    orange = images(np.array([[1.0, 0.5, 0.0], [np.nan] * 3]))
    changed = np.any(own[0, 0] != orange[0, 0], axis=-1)
    assert 10 < changed.sum() < 2000 and (orange[0, 0][changed, 0] > orange[0, 0][changed, 2]).mean() > 0.9
    assert np.array_equal(own[1], orange[1])
    assert np.array_equal(images(None), own)


def test_trials_judge_a_reached_grasp_a_success_and_a_missed_one_a_failure():
    from wgps.evaluate.baselines import OpenLoopPlanner
    from wgps.grasp.routine import judge_held
    from wgps.rollout import run_trials
    from wgps.trajopt import TrajOptConfig, init_controller

    T = 40
    world = make_world(2, f"sim.horizon={T}", "grasp.close_steps=8", "grasp.return_steps=16", "grasp.hold_steps=2")
    hold = init_controller(T, 32, world.initial_q, np.diag(world.mass_matrix()[0]), TrajOptConfig())
    conditions = np.array([[0.0, 0.0, 0.0], [0.03, -0.03, 0.7]])
    result = run_trials(world, _PerWorld(OpenLoopPlanner(), hold), conditions, np.random.default_rng(0))
    assert result.success.tolist() == [True, False], result.outcome
    assert result.samples.grasp_success.tolist() == [True, False]
    assert result.outcome.lift[0] > world.cfg.grasp.min_lift > abs(result.outcome.lift[1])
    # the routine's verdict is judge_held()'s on its own measurements (test_judge.py tests the judgement)
    out, g = result.outcome, world.cfg.grasp
    measured = (out.lift, out.closed_offset, out.pushed, out.slip, out.between_pads)
    success, reason = judge_held(*measured, g.min_lift, g.max_offset, g.max_slip, g.max_push)
    assert success.tolist() == out.success.tolist() and reason.tolist() == out.reason.tolist()
    # the held one: between the pads, still in the hand, not pushed; the missed one: none of that
    assert out.between_pads.tolist() == [True, False]
    assert out.slip[0] < g.max_slip and out.pushed[0] < g.max_push and out.posture_offset[0] < 0.02
    summary = result.summary()
    assert summary["grasp_success"] == 0.5 and summary["rollouts"] == 2
    # measured: 1.3 cm at the planned posture, 16 cm where the hold left the gripper
    assert 0.05 < summary["final_eef_distance_m"] < 0.15
    # the diagnostics say why: the held one reached its grasp, the other never came near the object
    held, missed = result.per_trial()
    assert (held["reason"], missed["reason"]) == ("held", "missed")
    assert held["reach_xy_cm"] < 2.0 and abs(held["reach_z_cm"]) < 2.0 and held["final_eef_cm"] < 2.0  # measured 1.2
    assert missed["reach_xy_cm"] + abs(missed["reach_z_cm"]) > 10.0 and missed["lift_cm"] < 0.5
    for t in (held, missed):  # the horizontal reach splits into its parts along and square to the closing
        assert math.isclose(math.hypot(t["reach_closing_cm"], t["reach_lateral_cm"]), t["reach_xy_cm"], abs_tol=2e-3)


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


def test_a_policy_runs_only_under_the_camera_it_was_trained_on(tmp_path):
    import torch

    from wgps.config import to_dict
    from wgps.policy.networks import PolicyNet
    from wgps.policy.policy import GaussianPolicy, camera_mismatch, load_policy, save_policy
    from wgps.scene.stage import load_task

    cfg = load_config(WorldConfig, PROJECT_ROOT / "configs/mdgps_cylinder.toml")
    view = load_task(cfg.scene).camera.view()
    assert camera_mismatch(view, view) is None and camera_mismatch(None, view) is None  # None: an older file
    moved = json.loads(json.dumps(view))
    moved["camera_to_world"][2][3] += 0.05
    assert "trained with the camera at" in camera_mismatch(moved, view)
    wider = {**view, "vertical_fov_deg": view["vertical_fov_deg"] + 5}
    assert camera_mismatch(wider, view) is not None
    torch.manual_seed(0)
    save_policy(tmp_path / "policy.pt", GaussianPolicy(PolicyNet(cfg.camera.height)), to_dict(cfg), "test", moved)
    assert load_policy(tmp_path)[0].camera == moved
    r = evaluate("--policy", str(tmp_path), "--objects", "cylinder", "--trials", "1", "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "trained with the camera at" in r.stderr and "--scene.stage" in r.stderr


@pytest.mark.slow
def test_evaluate_writes_tables_and_reports_unholdable(untrained_policy):
    root = untrained_policy
    out = root / "out"
    args = ["--policy", str(root / "run"), "--objects", f"cylinder,{root / 'crate.stl'}", "--trials", "2"]
    args += ["--pose-error", "0,0.03", "--controls", "blanked,given-pose", "--random-colours", "--out", str(out), *TINY]
    r = evaluate(*args)
    assert r.returncode == 0, r.stderr[-3000:]
    for name in (
        *("success.md", "success.csv", "success.png", "robustness.md", "robustness.csv", "robustness.png"),
        *("diagnostics.md", "trials.csv"),
    ):
        assert (out / name).is_file(), name
    table = (out / "success.md").read_text()
    assert "open-loop planner" in table and "run" in table
    assert "cannot grasp" in table and "too large for the gripper" in table  # the crate is reported, not skipped
    assert "cylinder (random colours)" in table and "sees no image" in table
    rob = (out / "robustness.csv").read_text()
    assert "image blanked" in rob and "image at given pose" in rob and rob.count("\n") == 1 + 2 * 4
    # every trial of every measured cell, with its reason: 3 success cells (the policy's on the cylinder in
    # random colours among them) + 8 robustness cells, 2 trials each
    trials_csv = (out / "trials.csv").read_text().splitlines()
    assert len(trials_csv) == 1 + 11 * 2
    assert trials_csv[0].startswith("variant,object,pose_error_m,trial,success,reason")
    # an 8-step episode reaches nothing: the planner's and the untrained policy's trials are all misses
    assert all(line.split(",")[5] in ("missed", "pushed away") for line in trials_csv[1:])
    # run again: every result comes from cells.json, the tables are the same
    r2 = evaluate(*args)
    assert r2.returncode == 0, r2.stderr[-3000:]
    assert "(0 results measured, 11 reused" in r2.stdout
    assert (out / "success.md").read_text() == table and (out / "robustness.csv").read_text() == rob


@pytest.mark.slow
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
    r = evaluate("--objects", "cylinder", "--pose-error", "0.03", "--robust-objects", "nut", "--out", str(tmp_path))
    assert r.returncode == 2 and r.stderr.strip().splitlines() == ["error: --robust-objects 'nut': not among --objects"]
    r = evaluate("--objects", "cylinder", "--pose-error", "0.03", "--controls", "blanked,dim", "--out", str(tmp_path))
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        "error: --controls 'blanked,dim': choose from blanked, given-pose (comma-separated), or 'none'"
    ]


@pytest.mark.slow
def test_planner_alone_grasps_a_part_without_any_policy(tmp_path):
    """No --policy: the open-loop planner on the default world, here the full episode on a generated nut."""
    out = tmp_path / "planner"
    r = evaluate(
        "--split", "test", "--objects", "scenes/parts/test/test_nut_1.usda", "--trials", "2", "--out", str(out)
    )
    assert r.returncode == 0, r.stderr[-3000:]
    lines = (out / "trials.csv").read_text().splitlines()
    assert len(lines) == 3 and all(",held," in line for line in lines[1:]), lines
    r = evaluate("--objects", "cube", "--no-baseline", "--out", str(tmp_path / "none"))
    assert r.returncode != 0 and r.stderr.strip().splitlines() == [
        "error: nothing to evaluate: give --policy, or leave out --no-baseline to evaluate the planner"
    ]


@pytest.mark.slow
def test_cells_on_two_ray_workers_are_the_cells_of_one(tmp_path):
    """The committed all-primitives policy (its images) and the planner on two objects, at a pose error too,
    full episodes where trials are held and trials fail: the same trials whether the cells run in this
    process or on two Ray actors, one of which dies (SIGKILL) mid-cell and is replaced."""
    args = ["--policy", "results/policies/primitives.pt", "--objects", "cube,scenes/parts/dev/dev_nut_0.usda"]
    args += ["--trials", "2", "--pose-error", "0.05", "--robust-objects", "cube", "--controls", "none"]
    one, two = tmp_path / "one", tmp_path / "two"
    r = evaluate(*args, "--out", str(one))
    assert r.returncode == 0, r.stderr[-2000:]
    once = tmp_path / "killed-once"
    r = evaluate(
        *args, "--out", str(two), "--workers", "2", env={"WGPS_KILL_AT": "sample:150", "WGPS_KILL_ONCE": str(once)}
    )
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr[-3000:]
    assert once.exists(), "no worker was killed"
    assert "pid=" not in r.stdout + r.stderr  # without --verbose, Ray keeps the actors' output in its logs
    for name in ("trials.csv", "success.csv", "robustness.csv"):
        assert (one / name).read_text() == (two / name).read_text(), name
    reasons = [line.split(",")[5] for line in (one / "trials.csv").read_text().splitlines()[1:]]
    assert len(reasons) == 12 and "held" in reasons, reasons


@pytest.mark.slow
def test_reach_profile_tool_fits_the_final_height(tmp_path):
    """wgps reach-profile runs the committed policy on two objects of different grasp heights and
    writes one row per object and the fitted line."""
    import csv

    r = subprocess.run(
        [*WGPS, "reach-profile", "--policy", "results/policies/primitives.pt"]
        + ["--objects", "nut,cylinder", "--trials", "1", "--out", str(tmp_path)],
        cwd=PROJECT_ROOT,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    rows = list(csv.DictReader(open(tmp_path / "reach_profile.csv")))
    assert [row["object"] for row in rows] == ["nut", "cylinder"]
    heights = [float(row["grasp_height_cm"]) for row in rows]
    assert heights[0] < heights[1]  # the nut's grasp is the lowest the fingertips reach, the cylinder's its middle
    assert all(np.isfinite(float(v)) for row in rows for v in list(row.values())[1:])
    assert "final height = " in (tmp_path / "reach_profile.md").read_text()


def test_policies_are_named_by_their_run_and_never_share_a_name(tmp_path):
    """Two runs' policy.pt files are two table rows (their folders' names), not one name twice."""
    from wgps.evaluate.options import policy_labels
    from wgps.recording import recording_path

    (tmp_path / "run").mkdir()
    runs = [tmp_path / "seed0/policy.pt", tmp_path / "seed1/policy.pt", tmp_path / "run", tmp_path / "primitives.pt"]
    assert policy_labels(runs) == ["seed0", "seed1", "run", "primitives"]
    assert policy_labels([tmp_path / "a/policy.pt", tmp_path / "b/a/policy.pt", tmp_path / "a.pt"]) == [
        "a",
        "a_2",
        "a_3",
    ]
    assert policy_labels([Path("policy.pt")]) == ["policy"]
    # their recordings too: a dot in a policy's name is not a file suffix
    assert recording_path(tmp_path, "br0.1_s0", "cylinder") != recording_path(tmp_path, "br0.2_s0", "cylinder")
    assert recording_path(tmp_path, "run", "x/crate.stl") == tmp_path / "run_crate.usdc"
