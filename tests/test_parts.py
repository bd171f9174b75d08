"""The generated test parts in scenes/parts (``wgps parts``) and the demo on them.

Fast tests read the checked-in sets and regenerate them in a temporary folder (a few seconds); the
demo test builds two Worlds and is marked ``slow``.
"""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from conftest import numbers_hold
from pxr import Usd, UsdGeom, UsdPhysics

from wgps.config import PROJECT_ROOT, SceneConfig
from wgps.scene import parts, parts_gen
from wgps.scene.objects import resolve_object
from wgps.scene.stage import load_task

SETS = {f"parts-{s}": PROJECT_ROOT / "scenes" / "parts" / s for s in ("dev", "test", "primitives", "vision", "shapes")}


def manifest_entries() -> list[tuple[str, dict]]:
    out = []
    for set_name, folder in SETS.items():
        manifest = folder / parts.MANIFEST
        if manifest.is_file():
            out += [(set_name, e) for e in json.loads(manifest.read_text())["parts"]]
    return out


ENTRIES = manifest_entries()


def usd_mesh(path: Path) -> tuple[trimesh.Trimesh, float]:
    stage = Usd.Stage.Open(str(path))
    geom = UsdGeom.Mesh(stage.GetPrimAtPath("/Object/geom"))
    points = np.array(geom.GetPointsAttr().Get(), dtype=np.float64)
    faces = np.array(geom.GetFaceVertexIndicesAttr().Get(), dtype=np.int64).reshape(-1, 3)
    mass = UsdPhysics.MassAPI(stage.GetDefaultPrim()).GetMassAttr().Get()
    return trimesh.Trimesh(points, faces, process=False), float(mass)


def test_sets_are_listed_and_complete():
    assert parts.part_sets() == ["parts-dev", "parts-primitives", "parts-shapes", "parts-test", "parts-vision"]
    paths = parts.part_set("parts-test")
    assert len(paths) == 2 * len(parts.FAMILIES)
    assert all(p.suffix == ".usda" and p.is_file() and p.with_suffix(".stl").is_file() for p in paths)
    assert {parts.part_info(p)["family"] for p in paths} == set(parts.FAMILIES)
    dev = {p.stem for p in parts.part_set("parts-dev")}
    assert not dev & {p.stem for p in paths}, "the two sets must not share file names"
    shapes = parts.part_set("parts-shapes")
    assert {parts.part_info(p)["family"] for p in shapes} == set(parts.FAMILIES)
    sizes = {tuple(parts.part_info(p)["size"]) for p in [*paths, *parts.part_set("parts-dev")]}
    assert not sizes & {tuple(parts.part_info(p)["size"]) for p in shapes}, "vision's shapes must be other parts"
    expanded = parts.expand_objects(["cylinder", "parts-test", "a/b.stl"])
    assert expanded[0] == "cylinder" and expanded[-1] == "a/b.stl" and len(expanded) == len(paths) + 2
    known = "parts-dev, parts-primitives, parts-shapes, parts-test, parts-vision"
    with pytest.raises(parts.PartError, match=f"unknown part set 'parts-nope'.*{known}"):
        parts.part_set("parts-nope")
    boxes = parts.part_set("parts-primitives:box")
    assert len(boxes) == 4 and {parts.part_info(p)["family"] for p in boxes} == {"box"}
    spheres = [str(p) for p in parts.part_set("parts-primitives:sphere")]
    assert parts.expand_objects(["parts-primitives:sphere"]) == spheres
    with pytest.raises(parts.PartError, match="has no family 'nut' .*box, cylinder, sphere"):
        parts.part_set("parts-primitives:nut")


def _assert_same_part(kept: Path, made: Path) -> None:
    """Another CPU (AVX2 against AVX-512) can order a boolean's triangles differently and round the last
    digit otherwise: the parts must still be the same solids, with the same recorded properties."""
    if kept.suffix == ".json":
        a, b = json.loads(kept.read_text()), json.loads(made.read_text())
        assert a.keys() == b.keys() and numbers_hold(b, a, 1e-4), f"{kept} differs"
    elif kept.suffix == ".stl":
        a, b = trimesh.load_mesh(kept), trimesh.load_mesh(made)
        assert np.allclose(a.bounds, b.bounds, atol=1e-6), f"{kept} differs"
        assert np.isclose(a.volume, b.volume, rtol=1e-4) and np.isclose(a.area, b.area, rtol=1e-4), f"{kept} differs"
        assert len(a.faces) == len(b.faces), f"{kept} differs"
    else:  # the USD copy of the STL: its solid and its physics
        (ga, ma), (gb, mb) = usd_mesh(kept), usd_mesh(made)
        assert np.allclose(ga.bounds, gb.bounds, atol=1e-6) and np.isclose(ga.volume, gb.volume, rtol=1e-4), kept
        assert np.isclose(ma, mb, rtol=1e-4), f"{kept}: mass {ma} != {mb}"


def test_tool_is_deterministic_and_the_sets_are_up_to_date(tmp_path, capsys):
    """Regenerating the sets reproduces the checked-in parts (the same manifest and the same solids); another
    seed gives other parts."""
    from wgps.cli import main

    assert main(["parts", "--out", str(tmp_path)]) == 0
    for folder in SETS.values():
        made = tmp_path / folder.name
        names = sorted(p.name for p in folder.iterdir())
        assert names == sorted(p.name for p in made.iterdir())
        for name in names:
            if (folder / name).read_bytes() != (made / name).read_bytes():
                _assert_same_part(folder / name, made / name)
        per_part = sum(p.stat().st_size for p in folder.iterdir()) / (len(names) // 2)
        assert per_part < 30_000, "keep a set small enough to commit"
    assert main(["parts", "--set", "dev", "--seed", "5", "--count", "1", "--out", str(tmp_path / "other")]) == 0
    other = json.loads((tmp_path / "other" / "dev" / parts.MANIFEST).read_text())["parts"]
    dev = json.loads((SETS["parts-dev"] / parts.MANIFEST).read_text())["parts"]
    assert len(other) == len(parts.FAMILIES)
    assert [e["size"] for e in other] != [e["size"] for e in dev[:: parts.SET_COUNTS["dev"]]]
    again = parts_gen.make_part("gear", 1234, 0)
    same = parts_gen.make_part("gear", 1234, 0)
    assert np.array_equal(again.mesh.vertices, same.mesh.vertices) and again.mass == same.mass


@pytest.mark.parametrize(("set_name", "entry"), ENTRIES, ids=[e["name"] for _, e in ENTRIES])
def test_part_is_plausible_and_loads(set_name, entry):
    per_set = {f"parts-{s}": parts.SET_COUNTS[s] * len(parts.SET_FAMILIES[s]) for s in parts.SET_SEEDS}
    assert len(ENTRIES) == sum(per_set.values()), "run wgps parts"
    usd = SETS[set_name] / f"{entry['name']}.usda"
    stl = usd.with_suffix(".stl")
    mesh = trimesh.load_mesh(stl)  # processed: the STL's per-face vertices welded
    assert mesh.is_watertight and mesh.is_volume
    geom, usd_mass = usd_mesh(usd)
    assert geom.is_watertight, "the USD mesh must be closed without welding"
    assert np.allclose(geom.bounds, mesh.bounds, atol=1e-6)

    ext = mesh.extents
    assert np.allclose(ext, entry["size"], atol=2e-5)
    assert parts_gen.ACROSS_RANGE[0] <= max(ext[:2]) <= parts_gen.ACROSS_RANGE[1]
    assert parts_gen.HEIGHT_RANGE[0] <= ext[2] <= parts_gen.HEIGHT_RANGE[1]
    assert ext.min() >= parts_gen.MIN_SIDE
    # The frame is the bottom centre of the bounding box.
    lo, hi = mesh.bounds
    assert np.allclose([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]], 0.0, atol=1e-6)

    assert parts_gen.MASS_RANGE[0] <= entry["mass"] <= parts_gen.MASS_RANGE[1]
    primitive = entry["family"] in parts.PRIMITIVE_FAMILIES
    density = parts_gen.PRIMITIVE_DENSITY_RANGE if primitive else parts_gen.DENSITY_RANGE
    assert density[0] <= entry["density"] <= density[1]
    if entry["family"] == "sphere":  # a faceted ball on a face: a little lower and narrower than its diameter
        d = entry["params"]["diameter"]
        assert parts_gen.PRIMITIVE_WIDTH[0] <= d <= parts_gen.PRIMITIVE_WIDTH[1]
        assert 0.85 * d < ext.min() <= ext.max() <= d
    elif primitive:
        assert parts_gen.PRIMITIVE_HEIGHT[0] <= ext[2] <= parts_gen.PRIMITIVE_HEIGHT[1]
        assert parts_gen.PRIMITIVE_WIDTH[0] <= min(ext[:2]) <= max(ext[:2]) <= parts_gen.PRIMITIVE_WIDTH[1] + 1e-6
    assert entry["mass"] == pytest.approx(entry["density"] * mesh.volume, rel=1e-3)
    assert usd_mass == pytest.approx(entry["mass"], rel=1e-6)

    # Resting pose: the centre of mass (of the solid, and of the convex hull the simulator collides
    # and weighs) projects inside the support polygon.
    assert parts_gen.support_margin(mesh) > 0.0
    assert parts_gen.support_margin(mesh.convex_hull) > 0.0
    # ...with room to spare: a pose that tips at 1.4 deg (the first test_blob_0) tumbled at rest.
    assert parts_gen.tipping_angle(mesh.convex_hull) > parts_gen.MIN_HULL_TIP_DEG

    assert resolve_object(str(usd)) == (usd.stem, str(usd.resolve()))
    assert resolve_object(str(stl), 1.0, entry["mass"])[0] == stl.stem
    task = load_task(dataclasses.replace(SceneConfig(), object=str(usd)))  # every loader check of the object
    assert task.object_mass == pytest.approx(entry["mass"], rel=1e-6)


@pytest.mark.slow
def test_demo_tabulates_graspable_and_ungraspable_parts(tmp_path):
    """One small generated part and a 30 cm crate: a row each, the crate with its reason, no abort."""
    from wgps.cli import main

    crate = tmp_path / "crate 30cm.stl"
    trimesh.creation.box((0.3, 0.3, 0.2)).export(crate)
    part = next(p for p in parts.part_set("parts-test") if p.stem == "test_nut_1")
    out = tmp_path / "demo"
    # One condition (one world per object) keeps the test short.
    argv = ["--objects", f"{part},{crate}", "--out", str(out), "--no-record", "--scene.conditions", "[[0,0,0]]"]
    assert main(["demo", *argv]) in (0, 1)
    with open(out / "grasps.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["object"] for r in rows] == ["test_nut_1", "crate 30cm"]
    nut, box = rows
    assert nut["family"] == "nut" and nut["size_mm"] and int(nut["trials"]) == 1 and not nut["note"]
    assert box["family"] == "" and int(box["trials"]) == 0
    assert box["note"].startswith("cannot grasp: object is too large for the gripper")
    table = (out / "grasps.md").read_text()
    assert "| test_nut_1 | nut |" in table and "too large for the gripper" in table
    assert (out / "view_test_nut_1.png").is_file() and not (out / "view_crate_30cm.png").exists()


def _test_part(stem: str) -> Path:
    return next(p for p in parts.part_set("parts-test") if p.stem == stem)


@pytest.mark.slow
@pytest.mark.parametrize("stem", ["test_washer_0", "test_bolt_1", "test_bracket_1"])
def test_flat_small_and_light_parts_are_pinched_and_held(stem):
    """A 7 mm washer lying flat, a 10 mm x 22 g bolt lying down and a 22 g bracket: pinched by the
    fingertips 1 mm above the table, lifted and held without slip (MuJoCo's grasp routine)."""
    from conftest import make_world

    from wgps.grasp.scripted import scripted_grasp

    world = make_world(2, f"scene.object={_test_part(stem)}", "scene.conditions=[[0.0, 0.0, 0.0], [0.03, -0.04, 1.1]]")
    out = scripted_grasp(world)
    assert out.success.all(), f"{stem}: reasons {out.reason}, lift {out.lift}, slip {out.slip}"
    assert (out.slip < 0.005).all(), f"{stem}: slip {out.slip}"


@pytest.mark.slow
def test_light_flat_part_rests_through_an_episode():
    """The bracket (76 g, many contact points) stays where it was put over the 100-step episode; with
    the robot's contact stiffness on the object (1e4 N/m instead of 2e4 N/m per kg) it was launched."""
    from conftest import make_world

    from wgps.transforms import matrix_from_quat

    world = make_world(3, f"scene.object={_test_part('test_bracket_0')}")
    start = world.object_poses().copy()
    for _ in range(world.cfg.sim.horizon):
        world.step(np.zeros((3, 7)))
    end = world.object_poses()
    assert np.linalg.norm(end[:, :3] - start[:, :3], axis=1).max() < 0.005
    for a, b in zip(start, end):
        cos_tilt = (np.trace(matrix_from_quat(a[3:]).T @ matrix_from_quat(b[3:])) - 1) / 2
        assert np.degrees(np.arccos(np.clip(cos_tilt, -1, 1))) < 3.0
