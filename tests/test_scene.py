"""Scene loading and validation, without simulating."""

from __future__ import annotations

import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from wgps.config import PROJECT_ROOT, SceneConfig
from wgps.scene import stage as scene_stage
from wgps.scene.objects import ObjectError
from wgps.scene.prims import SceneError
from wgps.scene.robot import ARM_JOINTS, ROBOT_URI_SCHEME, GripperGeometry, build_right_arm_urdf, find_package_urdf
from wgps.scene.validate import validate_stage

TASK = PROJECT_ROOT / "scenes" / "task.usda"


def test_task_stage_is_valid():
    stage = scene_stage._open_stage(TASK)
    assert validate_stage(stage) == []
    task = scene_stage.load_task(SceneConfig())
    assert task.object_name == "cylinder"
    assert abs(task.table_top_z - 0.75) < 1e-6
    assert task.camera.width == task.camera.height == 150
    assert np.allclose(task.object_mesh.extents, [0.05, 0.05, 0.08], atol=2e-3)
    assert task.initial_q.shape == (7,)


@pytest.mark.parametrize("name", ["cube", "sphere", "duck", "nut", "mechanical_part"])
def test_object_substitution(name):
    task = scene_stage.load_task(SceneConfig(object=name))
    assert task.object_name == name
    assert 0.01 < task.object_mesh.extents.max() < 0.07
    assert 0.02 <= task.object_mass <= 0.2


def test_user_mesh_file(tmp_path):
    import trimesh

    path = tmp_path / "bolt_head.stl"
    trimesh.creation.cylinder(radius=15.0, height=30.0).export(path)  # millimetres
    task = scene_stage.load_task(SceneConfig(object=str(path), object_scale=0.001))
    assert np.allclose(task.object_mesh.extents, [0.03, 0.03, 0.03], atol=1e-3)
    assert task.object_mesh.bounds[0][2] == pytest.approx(0.0, abs=1e-6)


def test_missing_and_broken_inputs(tmp_path):
    with pytest.raises(ObjectError, match="not found"):
        scene_stage.load_task(SceneConfig(object=str(tmp_path / "nope.stl")))
    with pytest.raises(ObjectError, match="unknown object"):
        scene_stage.load_task(SceneConfig(object="teapot"))
    bad = tmp_path / "bad.stl"
    bad.write_text("this is not a mesh")
    with pytest.raises(ObjectError, match="bad.stl"):
        scene_stage.load_task(SceneConfig(object=str(bad)))
    with pytest.raises(SceneError, match="not found"):
        scene_stage.load_task(SceneConfig(stage=str(tmp_path / "none.usda")))
    broken = tmp_path / "broken.usda"
    broken.write_text('#usda 1.0\ndef Xform "World" {\n  this is not usd\n')
    with pytest.raises(SceneError, match="broken.usda"):
        scene_stage.load_task(SceneConfig(stage=str(broken)))


def test_validate_lists_each_problem(tmp_path):
    from pxr import Sdf, Usd

    stage = Usd.Stage.Open(str(TASK))
    stage.RemovePrim("/World/Camera")
    stage.GetPrimAtPath("/World/Robot").GetAttribute("wgps:robot:urdf").Set("/no/such/baxter.urdf")
    path = tmp_path / "task.usda"
    stage.GetRootLayer().Export(str(path))
    # The exported copy references objects next to it: point it back at the shipped objects.
    layer = Sdf.Layer.FindOrOpen(str(path))
    spec = layer.GetPrimAtPath("/World/Object")
    spec.referenceList.explicitItems = [Sdf.Reference(str(PROJECT_ROOT / "scenes" / "objects" / "cube.usda"))]
    layer.Save()
    problems = validate_stage(Usd.Stage.Open(str(path)))
    assert any("camera" in p for p in problems)
    assert any("robot URDF not found" in p for p in problems)
    r = subprocess.run(
        [sys.executable, "-m", "wgps", "inspect", str(path), "--validate"],
        cwd=PROJECT_ROOT,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 1
    assert "invalid: no camera" in r.stdout and "Traceback" not in r.stderr


@pytest.mark.slow
def test_inspect_missing_file_is_one_line():
    r = subprocess.run(
        [sys.executable, "-m", "wgps", "inspect", "no_such_scene.usda"],
        cwd=PROJECT_ROOT,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2
    errors = [line for line in r.stderr.splitlines() if line.startswith("error:")]
    assert errors == [f"error: USD stage not found: {PROJECT_ROOT / 'no_such_scene.usda'}"]
    assert "Traceback" not in r.stderr


def test_right_arm_matches_urdf():
    urdf = find_package_urdf(ROBOT_URI_SCHEME + "robots/baxter_description/urdf/baxter.urdf")
    desc = build_right_arm_urdf(urdf, GripperGeometry())
    full = {j.get("name"): j for j in ET.parse(urdf).getroot().findall("joint")}
    cut = {j.get("name"): j for j in ET.fromstring(desc.urdf_xml).findall("joint")}
    for name in ARM_JOINTS:
        a, b = full[name].find("limit").attrib, cut[name].find("limit").attrib
        assert a == b
    links = {link.get("name"): link for link in ET.fromstring(desc.urdf_xml).findall("link")}
    assert float(links["right_upper_shoulder"].find("inertial/mass").get("value")) == pytest.approx(5.70044)
    assert desc.gripper.max_opening > 0.07  # wider than the largest object's narrowest width


@pytest.mark.slow
def test_inspect_json_render_record(tmp_path):
    import json

    png, usda = tmp_path / "view.png", tmp_path / "roll.usda"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "wgps",
            "inspect",
            str(TASK),
            "--json",
            "--render",
            str(png),
            "--record",
            str(usda),
            "--steps",
            "3",
        ],
        cwd=PROJECT_ROOT,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert [j["name"] for j in summary["joints"][:7]] == list(ARM_JOINTS)
    assert summary["camera"]["resolution"] == [150, 150]
    assert png.stat().st_size > 500
    from pxr import Usd

    stage = Usd.Stage.Open(str(usda))
    assert stage.GetEndTimeCode() >= 3


@pytest.mark.slow
def test_object_too_large_is_one_line(tmp_path):
    import trimesh

    big = tmp_path / "crate.stl"
    trimesh.creation.box(extents=(0.15, 0.12, 0.05)).export(big)
    r = subprocess.run(
        [sys.executable, "-m", "wgps", "inspect", str(TASK), "--object", str(big)],
        cwd=PROJECT_ROOT,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2
    assert "error: object is too large for the gripper" in r.stderr and "Traceback" not in r.stderr
