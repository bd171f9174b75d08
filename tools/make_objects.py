#!/usr/bin/env python
"""Regenerate the six target-object USD files in ``scenes/objects/``.

Every file follows one convention so the scene loader can swap objects without special cases:

* stage metadata: upAxis Z, metersPerUnit 1, kilogramsPerUnit 1 (SI units throughout);
* defaultPrim ``/Object``: an Xform with RigidBodyAPI and MassAPI (explicit mass) and
  ``wgps:*`` customData (read back with ``prim.GetCustomDataByKey("wgps:description")``;
  USD stores a ``:`` key as a nested ``wgps`` dictionary);
* the object frame origin is the bottom centre of the bounding box, in the most stable
  resting pose, so a frame at the origin with identity orientation rests on z = 0;
* one child ``/Object/geom`` with CollisionAPI, a non-red displayColor (the robot is red) and a
  physics-purpose binding to ``/Object/PhysicsMaterial`` (friction 1, restitution 0).

Run from anywhere: ``python tools/make_objects.py [--out DIR]``. The output is deterministic,
so re-running it on an unchanged checkout leaves the files byte-identical.
"""

from __future__ import annotations

import argparse
import importlib.util
import site
import sys
from pathlib import Path

import manifold3d
import numpy as np
import shapely.geometry
import trimesh
from pxr import Gf, Usd, UsdGeom

from wgps.scene.object_usd import define_mesh, finish_geom, new_object_stage
from wgps.scene.parts import rest

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = REPO_ROOT / "scenes" / "objects"

# Horizontal limit every object must respect: the parallel gripper opens 9 cm, and the
# tests demand <= 7 cm so there is margin on both fingers.
MAX_HORIZONTAL = 0.07

# Display colours (linear RGB). None of them is red: the robot is red, and a red object would
# be indistinguishable from the fingers in camera images.
BLUE = (0.10, 0.30, 0.90)
GREEN = (0.10, 0.70, 0.20)
YELLOW = (0.95, 0.85, 0.10)
YELLOW_ORANGE = (1.00, 0.72, 0.08)
METALLIC_GREY = (0.60, 0.62, 0.65)
LIGHT_ORANGE = (1.00, 0.86, 0.70)

SO100_SUBDIR = Path("cmeel.prefix/share/example-robot-data/robots/so_arm_description/meshes/so100")
# Wrist_Pitch_Roll is the most compact printed (not servo) SO-100 part: ~63 x 74 x 32 mm, so after
# scaling to 6 cm it is ~5 cm across its narrow side and ~2.8 cm tall, well inside a 9 cm grip.
# The other printed parts are either long and thin (jaws, arms: they would end up < 2 cm tall
# once scaled to 6 cm long), large (Base) or not watertight (Lower_Arm, Rotation_Pitch).
SO100_PART = "Wrist_Pitch_Roll.stl"
SO100_LICENSE = "Apache-2.0 (upstream https://github.com/TheRobotStudio/SO-ARM100, via example-robot-data)"
MAX_PART_FACES = 5000


class SetupError(RuntimeError):
    """A precondition for generating the files is missing (reported as one line, no traceback)."""


def save(stage: Usd.Stage, path: Path, triangles: int | None) -> None:
    """Export ``stage`` to ``path`` and print one summary line (triangles, bounding box)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    stage.GetRootLayer().Export(str(path))
    cache = UsdGeom.BBoxCache(Usd.TimeCode.Default(), [UsdGeom.Tokens.default_])
    box = cache.ComputeWorldBound(stage.GetDefaultPrim()).ComputeAlignedRange()
    lo, hi = np.array(box.GetMin()), np.array(box.GetMax())

    def fmt(v: np.ndarray) -> list[float]:
        return (np.round(v, 4) + 0.0).tolist()  # + 0.0 turns -0.0 into 0.0 for a clean log

    tris = "primitive" if triangles is None else f"{triangles} triangles"
    print(f"wrote {path.name}: {tris}, bbox min {fmt(lo)} max {fmt(hi)} size {fmt(hi - lo)} m")


def bottom_centre(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Translate ``mesh`` so its bounding box's bottom centre sits at the origin."""
    lo, hi = mesh.bounds
    mesh.apply_translation([-(lo[0] + hi[0]) / 2.0, -(lo[1] + hi[1]) / 2.0, -lo[2]])
    return mesh


def from_manifold(solid: manifold3d.Manifold) -> trimesh.Trimesh:
    """Convert a manifold3d solid to a trimesh (manifold output is closed and already welded)."""
    out = solid.to_mesh()
    return trimesh.Trimesh(
        vertices=np.asarray(out.vert_properties, dtype=np.float64)[:, :3],
        faces=np.asarray(out.tri_verts, dtype=np.int64),
        process=True,
    )


def ellipsoid(semi_axes: tuple[float, float, float], segments: int) -> manifold3d.Manifold:
    """A unit geodesic sphere scaled to ``semi_axes`` (manifold3d has no ellipsoid primitive)."""
    return manifold3d.Manifold.sphere(1.0, segments).scale(semi_axes)


# --------------------------------------------------------------------------------------------
# The six objects
# --------------------------------------------------------------------------------------------


def make_cylinder(out: Path) -> None:
    """Blue upright cylinder, radius 25 mm, height 80 mm (analytic collider)."""
    path = out / "cylinder.usda"
    stage, _ = new_object_stage("Blue upright cylinder, radius 25 mm, height 80 mm.", 0.1)
    radius, height = 0.025, 0.08
    geom = UsdGeom.Cylinder.Define(stage, "/Object/geom")
    geom.CreateAxisAttr(UsdGeom.Tokens.z)
    geom.CreateRadiusAttr(radius)
    geom.CreateHeightAttr(height)
    # USD primitives are centred on their origin; lift so the bottom face is at z = 0.
    geom.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, height / 2.0))
    finish_geom(stage, geom, BLUE)
    save(stage, path, None)


def make_cube(out: Path) -> None:
    """Green cube, 50 mm edge (analytic collider)."""
    path = out / "cube.usda"
    stage, _ = new_object_stage("Green cube, 50 mm edge.", 0.1)
    size = 0.05
    geom = UsdGeom.Cube.Define(stage, "/Object/geom")
    geom.CreateSizeAttr(size)
    geom.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, size / 2.0))
    finish_geom(stage, geom, GREEN)
    save(stage, path, None)


def make_sphere(out: Path) -> None:
    """Yellow sphere, radius 25 mm (analytic collider)."""
    path = out / "sphere.usda"
    stage, _ = new_object_stage("Yellow sphere, radius 25 mm.", 0.1)
    radius = 0.025
    geom = UsdGeom.Sphere.Define(stage, "/Object/geom")
    geom.CreateRadiusAttr(radius)
    geom.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, radius))
    finish_geom(stage, geom, YELLOW)
    save(stage, path, None)


def duck_mesh() -> trimesh.Trimesh:
    """Stylised rubber duck: ellipsoid body + sphere head + flattened beak + raised tail.

    Dimensions (before centring): ~6.2 cm long (x, beak towards +x), 3.8 cm wide, 5.5 cm tall
    (after the 3 mm base cut).
    """
    body = ellipsoid((0.024, 0.019, 0.017), 64).translate((0.0, 0.0, 0.017))
    # The head overlaps the body top by ~2.5 mm so the union is one solid, not two touching ones.
    head = manifold3d.Manifold.sphere(0.014, 48).translate((0.010, 0.0, 0.044))
    beak = ellipsoid((0.008, 0.0065, 0.003), 24).translate((0.026, 0.0, 0.042))
    # Tail: a small ellipsoid pitched up 35 degrees at the back of the body.
    tail = ellipsoid((0.008, 0.006, 0.0035), 24).rotate((0.0, -35.0, 0.0)).translate((-0.021, 0.0, 0.024))
    duck = manifold3d.Manifold.batch_boolean([body, head, beak, tail], manifold3d.OpType.Add)
    # Cut 3 mm off the round bottom: the flat base (~27 x 21 mm) makes upright a statically
    # stable pose with margin around the centre of mass, instead of a rocking ellipsoid
    # (a real rubber duck has a flat bottom too).
    duck = duck.trim_by_plane((0.0, 0.0, 1.0), 0.003)
    return bottom_centre(from_manifold(duck))


def make_duck(out: Path) -> None:
    """Yellow-orange procedural rubber duck mesh (convex-hull collider)."""
    path = out / "duck.usda"
    stage, _ = new_object_stage("Yellow-orange stylised rubber duck (procedural), ~6 cm long, beak towards +x.", 0.06)
    mesh = duck_mesh()
    define_mesh(stage, mesh, YELLOW_ORANGE)
    save(stage, path, len(mesh.faces))


def nut_mesh() -> trimesh.Trimesh:
    """Hex nut, 40 mm across flats, 22 mm tall, 22 mm through hole along z."""
    across_flats, height, hole_d = 0.040, 0.022, 0.022
    circumradius = across_flats / 2.0 / np.cos(np.pi / 6.0)
    # Corners at 0, 60, ... degrees: the flats face +-y, so a grasp along y closes on two flats.
    angles = np.arange(6) * np.pi / 3.0
    hexagon = shapely.geometry.Polygon(np.c_[np.cos(angles), np.sin(angles)] * circumradius)
    # 64 segments around the hole: smooth enough for rendering, cheap for everything else.
    hole = shapely.geometry.Point(0.0, 0.0).buffer(hole_d / 2.0, quad_segs=16)
    mesh = trimesh.creation.extrude_polygon(hexagon.difference(hole), height)
    # extrude_polygon duplicates the cap/side vertices; weld them so the shell is closed.
    mesh.merge_vertices()
    mesh.remove_unreferenced_vertices()
    if not mesh.is_watertight:
        raise SetupError("nut mesh is not watertight after merging vertices")
    return bottom_centre(mesh)


def make_nut(out: Path) -> None:
    """Metallic grey hex nut with its through hole (convex-hull collider)."""
    path = out / "nut.usda"
    # A solid steel nut this size would weigh ~0.17 kg; 0.14 kg keeps it inside the 0.05-0.15 kg
    # payload range even after float32 rounding of the stored value (0.15 -> 0.15000001).
    stage, _ = new_object_stage("Metallic grey hex nut, 40 mm across flats, 22 mm tall, 22 mm through hole.", 0.14)
    mesh = nut_mesh()
    # The collider is the convex hull, i.e. the hole is filled in for contact purposes: fine,
    # because the gripper grasps the nut from outside (on its flats), never through the hole.
    define_mesh(stage, mesh, METALLIC_GREY)
    save(stage, path, len(mesh.faces))


def find_so100_part(name: str) -> Path:
    """Locate an SO-100 STL of the example-robot-data package in any site-packages directory."""
    roots: list[Path] = []
    spec = importlib.util.find_spec("cmeel")
    if spec is not None and spec.origin is not None:
        roots.append(Path(spec.origin).resolve().parents[1])
    candidates = [*site.getsitepackages(), site.getusersitepackages(), *sys.path]
    roots.extend(Path(p) for p in candidates if p)
    for root in roots:
        path = root / SO100_SUBDIR / name
        if path.is_file():
            return path
    raise SetupError(
        f"SO-100 mesh {name} not found under <site-packages>/{SO100_SUBDIR}; "
        "install example-robot-data (pip install example-robot-data) in this environment"
    )


def simplify(mesh: trimesh.Trimesh, max_faces: int) -> trimesh.Trimesh:
    """Reduce ``mesh`` below ``max_faces`` with manifold3d's tolerance-bounded simplification.

    manifold3d is the only simplifier installed (no fast_simplification / open3d); it removes
    vertices only where the surface moves by less than the tolerance and keeps the mesh closed.
    The smallest tolerance (in source units, metres) that meets the budget is used.
    """
    if len(mesh.faces) <= max_faces:
        return mesh
    solid = manifold3d.Manifold(
        manifold3d.Mesh(
            vert_properties=np.asarray(mesh.vertices, dtype=np.float32),
            tri_verts=np.asarray(mesh.faces, dtype=np.uint32),
        )
    )
    for tolerance in (2e-5, 5e-5, 1e-4, 2e-4, 5e-4):
        reduced = solid.simplify(tolerance)
        if reduced.num_tri() <= max_faces:
            return from_manifold(reduced)
    raise SetupError(f"could not simplify the SO-100 part below {max_faces} faces")


def make_mechanical_part(out: Path) -> None:
    """Light orange printed SO-100 wrist part, scaled to ~6 cm (convex-hull collider)."""
    path = out / "mechanical_part.usda"
    source = find_so100_part(SO100_PART)
    mesh = trimesh.load_mesh(source, process=True)
    mesh = rest(simplify(mesh, MAX_PART_FACES))  # most probable resting pose, long side along x
    extent = mesh.extents
    scale = round(0.06 / max(extent[0], extent[1]), 4)
    mesh.apply_scale(scale)
    bottom_centre(mesh)
    if not 0.02 <= mesh.extents[2] <= 0.07:
        raise SetupError(f"scaled part height {mesh.extents[2]:.3f} m is outside 0.02-0.07 m")
    # Printed PLA at this size would weigh ~20 g. The mass is a solver compromise under Featherstone:
    # at 0.05 kg the convex hull's multi-point table contact chatters at the episode's 16 substeps
    # (the part tumbled within 2.5 s); at 0.07 kg and above it slips out of the 10 N grasp in one of
    # the test placements. 0.06 kg passes both, with little margin (see the session notes).
    stage, obj = new_object_stage(
        f"Light orange 3D-printed SO-100 robot part ({source.stem}), scaled to ~6 cm, stable pose.", 0.06
    )
    obj.SetCustomDataByKey("wgps:source", f"example-robot-data so_arm_description/meshes/so100/{source.name}")
    obj.SetCustomDataByKey("wgps:license", SO100_LICENSE)
    obj.SetCustomDataByKey("wgps:scale", float(scale))
    define_mesh(stage, mesh, LIGHT_ORANGE)
    save(stage, path, len(mesh.faces))


def main(argv: list[str] | None = None) -> int:
    """Write all six object files into ``--out`` (default: the repo's scenes/objects)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"output directory (default {DEFAULT_OUT})")
    args = parser.parse_args(argv)
    try:
        # Fail before writing anything: a half-regenerated directory is worse than none.
        find_so100_part(SO100_PART)
        for make in (make_cylinder, make_cube, make_sphere, make_duck, make_nut, make_mechanical_part):
            make(args.out)
    except SetupError as err:
        print(f"make_objects: error: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
