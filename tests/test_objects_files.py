"""Checks that the checked-in target objects in scenes/objects follow the object-file convention.

The files are produced by ``wgps scenes``; these tests only read them (fast, no
simulation), so a hand edit or a broken regeneration is caught before a scene loads it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import shapely.geometry
import trimesh
from pxr import Usd, UsdGeom, UsdPhysics, UsdShade

OBJECTS_DIR = Path(__file__).resolve().parents[1] / "scenes" / "objects"
NAMES = ["cylinder", "cube", "sphere", "duck", "nut", "mechanical_part"]
MESH_NAMES = ["duck", "nut", "mechanical_part"]
TOL = 1e-5  # metres; points are stored as float32


def open_stage(name: str) -> Usd.Stage:
    path = OBJECTS_DIR / f"{name}.usda"
    assert path.is_file(), f"{path} missing: run wgps scenes objects"
    stage = Usd.Stage.Open(str(path))
    assert stage is not None
    return stage


def object_bounds(stage: Usd.Stage) -> tuple[np.ndarray, np.ndarray]:
    cache = UsdGeom.BBoxCache(Usd.TimeCode.Default(), [UsdGeom.Tokens.default_])
    box = cache.ComputeWorldBound(stage.GetDefaultPrim()).ComputeAlignedRange()
    return np.array(box.GetMin()), np.array(box.GetMax())


def read_mesh(stage: Usd.Stage) -> trimesh.Trimesh:
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Object/geom"))
    points = np.array(mesh.GetPointsAttr().Get(), dtype=np.float64)
    faces = np.array(mesh.GetFaceVertexIndicesAttr().Get(), dtype=np.int64).reshape(-1, 3)
    return trimesh.Trimesh(points, faces, process=False)


@pytest.mark.parametrize("name", NAMES)
def test_stage_metadata_and_file_size(name: str) -> None:
    stage = open_stage(name)
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert UsdPhysics.GetStageKilogramsPerUnit(stage) == 1.0
    assert (OBJECTS_DIR / f"{name}.usda").stat().st_size < 2_000_000


@pytest.mark.parametrize("name", NAMES)
def test_object_prim(name: str) -> None:
    stage = open_stage(name)
    obj = stage.GetDefaultPrim()
    assert obj.GetPath() == "/Object"
    assert obj.IsA(UsdGeom.Xform)
    assert obj.HasAPI(UsdPhysics.RigidBodyAPI)
    assert obj.HasAPI(UsdPhysics.MassAPI)
    mass_attr = UsdPhysics.MassAPI(obj).GetMassAttr()
    assert mass_attr.HasAuthoredValue()
    assert 0.05 <= mass_attr.Get() <= 0.15
    description = obj.GetCustomDataByKey("wgps:description")
    assert isinstance(description, str) and description and "\n" not in description


@pytest.mark.parametrize("name", NAMES)
def test_geom_collision_color_material(name: str) -> None:
    stage = open_stage(name)
    geom = stage.GetPrimAtPath("/Object/geom")
    assert geom.IsValid()
    assert [c.GetName() for c in stage.GetDefaultPrim().GetChildren() if c.IsA(UsdGeom.Gprim)] == ["geom"]
    assert geom.HasAPI(UsdPhysics.CollisionAPI)

    color = UsdGeom.Gprim(geom).GetDisplayColorAttr().Get()
    assert color is not None and len(color) == 1
    r, g, b = color[0]
    # The robot is red: an object must not be red-dominant.
    assert not (r > 0.5 and r > 2.0 * g and r > 2.0 * b), f"{name} is red-ish: {tuple(color[0])}"

    material, _ = UsdShade.MaterialBindingAPI(geom).ComputeBoundMaterial("physics")
    assert material and material.GetPath() == "/Object/PhysicsMaterial"
    assert material.GetPrim().HasAPI(UsdPhysics.MaterialAPI)
    phys = UsdPhysics.MaterialAPI(material.GetPrim())
    assert phys.GetStaticFrictionAttr().Get() == pytest.approx(1.0)
    assert phys.GetDynamicFrictionAttr().Get() == pytest.approx(1.0)
    assert phys.GetRestitutionAttr().Get() == pytest.approx(0.0)


@pytest.mark.parametrize("name", NAMES)
def test_bounds_and_origin(name: str) -> None:
    lo, hi = object_bounds(open_stage(name))
    size = hi - lo
    assert size[0] <= 0.07 and size[1] <= 0.07, f"{name} horizontal size {size[:2]}"
    # Origin at the bottom centre of the bounding box: it rests on z = 0 at the identity pose.
    assert abs(lo[2]) < TOL
    assert np.allclose((lo[:2] + hi[:2]) / 2.0, 0.0, atol=TOL)


def test_primitives() -> None:
    # Keep each stage referenced while its prims are used: a dropped stage expires them.
    stages = {name: open_stage(name) for name in ("cylinder", "cube", "sphere")}
    cyl = UsdGeom.Cylinder(stages["cylinder"].GetPrimAtPath("/Object/geom"))
    assert cyl and cyl.GetAxisAttr().Get() == "Z"
    assert cyl.GetRadiusAttr().Get() == pytest.approx(0.025)
    assert cyl.GetHeightAttr().Get() == pytest.approx(0.08)
    cube = UsdGeom.Cube(stages["cube"].GetPrimAtPath("/Object/geom"))
    assert cube and cube.GetSizeAttr().Get() == pytest.approx(0.05)
    sphere = UsdGeom.Sphere(stages["sphere"].GetPrimAtPath("/Object/geom"))
    assert sphere and sphere.GetRadiusAttr().Get() == pytest.approx(0.025)
    for name, height in (("cylinder", 0.08), ("cube", 0.05), ("sphere", 0.05)):
        lo, hi = object_bounds(stages[name])
        assert hi[2] - lo[2] == pytest.approx(height)


@pytest.mark.parametrize("name", MESH_NAMES)
def test_mesh_convention(name: str) -> None:
    stage = open_stage(name)
    prim = stage.GetPrimAtPath("/Object/geom")
    mesh = UsdGeom.Mesh(prim)
    assert mesh
    assert set(mesh.GetFaceVertexCountsAttr().Get()) == {3}
    assert mesh.GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.none
    assert prim.HasAPI(UsdPhysics.MeshCollisionAPI)
    assert UsdPhysics.MeshCollisionAPI(prim).GetApproximationAttr().Get() == UsdPhysics.Tokens.convexHull
    extent = np.array(mesh.GetExtentAttr().Get())
    points = np.array(mesh.GetPointsAttr().Get())
    assert np.allclose(extent, [points.min(axis=0), points.max(axis=0)], atol=1e-7)


@pytest.mark.parametrize("name", MESH_NAMES)
def test_mesh_rests_stably(name: str) -> None:
    """The centre of mass projects inside the footprint on z = 0, so the pose is statically stable."""
    tm = read_mesh(open_stage(name))
    assert tm.is_watertight and tm.volume > 0
    hull = tm.convex_hull.vertices
    footprint = shapely.geometry.MultiPoint(hull[hull[:, 2] < 1e-4][:, :2]).convex_hull
    assert footprint.area > 0, f"{name} touches z = 0 in a point or a line"
    assert footprint.contains(shapely.geometry.Point(tm.center_mass[:2]))


def test_duck_dimensions() -> None:
    tm = read_mesh(open_stage("duck"))
    assert len(tm.faces) <= 5000
    length, width, height = tm.extents
    assert 0.055 <= length <= 0.065 and width <= 0.05 and 0.05 <= height <= 0.06


def test_nut_geometry() -> None:
    tm = read_mesh(open_stage("nut"))
    assert tm.is_watertight and tm.is_winding_consistent
    assert tm.euler_number == 0  # a torus-like solid: the hole goes all the way through
    assert tm.extents[2] == pytest.approx(0.022, abs=TOL)
    assert min(tm.extents[:2]) == pytest.approx(0.040, abs=TOL)  # across flats
    # Volume of a 40 mm A/F hexagon minus a 22 mm circle (64-gon), 22 mm tall.
    expected = (np.sqrt(3) / 2 * 0.040**2 - 32 * 0.011**2 * np.sin(2 * np.pi / 64)) * 0.022
    assert tm.volume == pytest.approx(expected, rel=1e-3)


def test_mechanical_part() -> None:
    stage = open_stage("mechanical_part")
    obj = stage.GetDefaultPrim()
    source = obj.GetCustomDataByKey("wgps:source")
    assert isinstance(source, str) and source.endswith(".stl") and "so100" in source
    assert "Apache-2.0" in obj.GetCustomDataByKey("wgps:license")
    assert 0.0 < obj.GetCustomDataByKey("wgps:scale") <= 1.0
    tm = read_mesh(stage)
    assert len(tm.faces) <= 5000
    assert max(tm.extents[:2]) == pytest.approx(0.06, abs=0.002)
    assert 0.02 <= tm.extents[2] <= 0.07
    # The gripper opens 9 cm; the narrower horizontal side must fit with margin.
    assert min(tm.extents[:2]) <= 0.07
