"""Regenerate the checked-in USD files: the task stage and the six catalogue objects.

    wgps scenes [all|stage|objects] [--out PATH] [--object cylinder]
                [--camera-eye X,Y,Z] [--camera-target X,Y,Z] [--camera-vfov DEG]

``all`` (the default) writes ``<out>/task.usda`` and ``<out>/objects/*.usda`` (``--out`` default
``scenes``); ``stage`` only the stage, to the file ``--out`` (default ``scenes/task.usda``);
``objects`` only the objects, into the folder ``--out`` (default ``scenes/objects``). The output is
deterministic: re-running it on an unchanged checkout leaves the files byte-identical.

The stage: table, camera, light, Baxter reference, object placement (``--object``: an object file of
``objects/`` next to the stage, without .usda). The camera arguments author another fixed view (a
policy is evaluated only under the view it was trained on; ``policy.pt`` records it).

The robot is *referenced*, not converted: ``/World/Robot`` carries the URI of Baxter's URDF in the
example-robot-data package (``wgps:robot:urdf``) and its base pose; wgps cuts the right arm out of
that URDF and adds it with ``ModelBuilder.add_urdf`` at load time. That keeps the robot's
inertias, limits and meshes exactly those of the installed package instead of a second copy.

The objects: every file follows one convention, so the scene loader can swap objects without special cases:

* stage metadata: upAxis Z, metersPerUnit 1, kilogramsPerUnit 1 (SI units throughout);
* defaultPrim ``/Object``: an Xform with RigidBodyAPI and MassAPI (explicit mass) and
  ``wgps:*`` customData (read back with ``prim.GetCustomDataByKey("wgps:description")``;
  USD stores a ``:`` key as a nested ``wgps`` dictionary);
* the object frame origin is the bottom centre of the bounding box, in the most stable
  resting pose, so a frame at the origin with identity orientation rests on z = 0;
* one child ``/Object/geom`` with CollisionAPI, a non-red displayColor (the robot is red) and a
  physics-purpose binding to ``/Object/PhysicsMaterial`` (friction 1, restitution 0).
"""

from __future__ import annotations

import argparse
import errno
import importlib.util
import math
import site
import sys
from pathlib import Path

import manifold3d
import numpy as np
import shapely.geometry
import trimesh
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdPhysics, UsdShade, Vt

from wgps.config import PROJECT_ROOT
from wgps.errors import WgpsError
from wgps.files import atomic_output, export_layer
from wgps.scene.object_usd import define_mesh, finish_geom, new_object_stage
from wgps.scene.parts_gen import rest

SHARED = {"out": None}
USES_WARP = False

SCENES_DIR = PROJECT_ROOT / "scenes"

# -- the stage ---------------------------------------------------------------------------------

TABLE_TOP_Z = 0.75
TABLE_CENTRE = (0.80, -0.30)
TABLE_SIZE = (0.80, 1.20, 0.05)
BAXTER_BASE_Z = 0.93
OBJECT_XY = (0.70, -0.30)
# Arm configuration (right_s0..right_w2 [rad]) with the gripper ~25 cm above the object, pointing down.
INITIAL_Q = (0.93, -0.80, -0.31, 1.56, 0.28, 0.86, -0.27)
# Camera: 45 deg down at the object's placement from 0.7 m, a 26 deg field of view. The gripper's start
# (25 cm up) is above the image, but the object covers twice the pixels of the earlier far view
# (scenes/task_far_camera.usda: eye (1.4, -0.3, 1.25), target (0.7, -0.3, 0.9), 40 deg), and the vision
# net finds the grasp centre of the nut, the duck and the mechanical part to 0.60, 0.62 and 1.25 cm instead of
# 1.04, 1.21 and 1.85 cm (the primitives: 0.5-0.75 cm under both views).
CAMERA_EYE = (1.195, -0.30, 1.275)
CAMERA_TARGET = (0.70, -0.30, 0.78)
CAMERA_VFOV_DEG = 26.2


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> Gf.Matrix4d:
    """Camera-to-world matrix of a USD camera (looks along local -Z, +Y up) at ``eye`` facing ``target``."""
    eye, target, up = Gf.Vec3d(*eye), Gf.Vec3d(*target), Gf.Vec3d(*up)
    back = (eye - target).GetNormalized()
    right = Gf.Cross(up, back).GetNormalized()
    true_up = Gf.Cross(back, right)
    m = Gf.Matrix4d(1.0)
    m.SetRow(0, Gf.Vec4d(right[0], right[1], right[2], 0.0))
    m.SetRow(1, Gf.Vec4d(true_up[0], true_up[1], true_up[2], 0.0))
    m.SetRow(2, Gf.Vec4d(back[0], back[1], back[2], 0.0))
    m.SetRow(3, Gf.Vec4d(eye[0], eye[1], eye[2], 1.0))
    return m


def add_material(stage, path: str, friction: float) -> UsdShade.Material:
    mat = UsdShade.Material.Define(stage, path)
    api = UsdPhysics.MaterialAPI.Apply(mat.GetPrim())
    api.CreateStaticFrictionAttr(friction)
    api.CreateDynamicFrictionAttr(friction)
    api.CreateRestitutionAttr(0.0)
    return mat


def make_stage(
    out: Path, object_name: str, eye=CAMERA_EYE, target=CAMERA_TARGET, vfov_deg: float = CAMERA_VFOV_DEG
) -> None:
    """Write the task stage ``out`` (replacing it in one step): the object ``object_name`` of ``objects/``."""
    with atomic_output(out) as tmp:  # beside out, so the stage's relative references resolve the same
        _author_stage(tmp, object_name, eye, target, vfov_deg)


def _author_stage(out: Path, object_name: str, eye, target, vfov_deg: float) -> None:
    out.unlink(missing_ok=True)
    stage = Usd.Stage.CreateNew(str(out))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdPhysics.SetStageKilogramsPerUnit(stage, 1.0)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())

    scene = UsdPhysics.Scene.Define(stage, "/World/PhysicsScene")
    scene.CreateGravityDirectionAttr(Gf.Vec3f(0.0, 0.0, -1.0))
    scene.CreateGravityMagnitudeAttr(9.81)

    # Table: one static box collider whose top face is the work surface.
    table = UsdGeom.Cube.Define(stage, "/World/Table")
    table.CreateSizeAttr(1.0)
    sx, sy, sz = TABLE_SIZE
    xf = UsdGeom.XformCommonAPI(table)
    xf.SetTranslate(Gf.Vec3d(TABLE_CENTRE[0], TABLE_CENTRE[1], TABLE_TOP_Z - sz / 2.0))
    xf.SetScale(Gf.Vec3f(sx, sy, sz))
    table.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(0.55, 0.42, 0.30)]))
    UsdPhysics.CollisionAPI.Apply(table.GetPrim())
    mat = add_material(stage, "/World/Materials/TableMaterial", 0.8)
    UsdShade.MaterialBindingAPI.Apply(table.GetPrim()).Bind(mat, UsdShade.Tokens.weakerThanDescendants, "physics")
    table.GetPrim().CreateAttribute("wgps:role", Sdf.ValueTypeNames.Token).Set("table")

    # Camera: fixed, in front of the table, looking back at the workspace and the robot.
    cam = UsdGeom.Camera.Define(stage, "/World/Camera")
    cam.CreateProjectionAttr(UsdGeom.Tokens.perspective)
    vertical_aperture = 20.955
    cam.CreateVerticalApertureAttr(vertical_aperture)
    cam.CreateHorizontalApertureAttr(vertical_aperture)
    cam.CreateFocalLengthAttr(vertical_aperture / (2.0 * math.tan(math.radians(vfov_deg) / 2.0)))
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.05, 10.0))
    cam.AddTransformOp().Set(look_at(eye, target))
    cam.GetPrim().CreateAttribute("wgps:resolution", Sdf.ValueTypeNames.Int2).Set(Gf.Vec2i(150, 150))

    light = UsdLux.DistantLight.Define(stage, "/World/Light")
    light.CreateIntensityAttr(3000.0)
    # A distant light shines along its local -Z: tilt it to come from above, behind the camera.
    UsdGeom.XformCommonAPI(light).SetRotate(Gf.Vec3f(0.0, 35.0, 20.0))

    # Robot: a reference to Baxter's URDF, cut to its right arm and given wgps's gripper at load time.
    robot = UsdGeom.Xform.Define(stage, "/World/Robot")
    UsdGeom.XformCommonAPI(robot).SetTranslate(Gf.Vec3d(0.0, 0.0, BAXTER_BASE_Z))
    prim = robot.GetPrim()
    prim.CreateAttribute("wgps:robot:urdf", Sdf.ValueTypeNames.String).Set(
        "example-robot-data://robots/baxter_description/urdf/baxter.urdf"
    )
    prim.CreateAttribute("wgps:robot:arm", Sdf.ValueTypeNames.Token).Set("right")
    prim.CreateAttribute("wgps:robot:initialJointPositions", Sdf.ValueTypeNames.FloatArray).Set(
        Vt.FloatArray(list(INITIAL_Q))
    )

    # Target object: a reference to one object file, placed on the table top.
    obj = UsdGeom.Xform.Define(stage, "/World/Object")
    obj.GetPrim().GetReferences().AddReference(f"./objects/{object_name}.usda")
    UsdGeom.XformCommonAPI(obj).SetTranslate(Gf.Vec3d(OBJECT_XY[0], OBJECT_XY[1], TABLE_TOP_Z))
    if not stage.GetRootLayer().Save():
        raise OSError(errno.EIO, "USD could not save the layer", str(out))


def _point(text: str) -> tuple[float, float, float]:
    values = tuple(float(v) for v in text.split(","))
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{text!r}: needs three finite numbers x,y,z [m]")
    return values


# -- the objects -------------------------------------------------------------------------------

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


class SetupError(WgpsError):
    """A precondition for generating the files is missing (reported as one line, no traceback)."""


def save(stage: Usd.Stage, path: Path, triangles: int | None) -> None:
    """Export ``stage`` to ``path`` and print one summary line (triangles, bounding box)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    export_layer(stage.GetRootLayer(), path)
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


# -- the six objects -------------------------------------------------------------------------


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


def add_arguments(p) -> None:
    p.add_argument("what", nargs="?", choices=("all", "stage", "objects"), default="all", help="what to write")
    p.add_argument("--object", default="cylinder", help="the stage's object: a file in objects/ (without .usda)")
    p.add_argument("--camera-eye", type=_point, default=CAMERA_EYE, help="camera position x,y,z [m]")
    p.add_argument("--camera-target", type=_point, default=CAMERA_TARGET, help="point it looks at x,y,z [m]")
    p.add_argument("--camera-vfov", type=float, default=CAMERA_VFOV_DEG, help="vertical field of view [deg]")


def make_objects(out: Path) -> None:
    """Write all six object files into the folder ``out``."""
    # Fail before writing anything: a half-regenerated directory is worse than none.
    find_so100_part(SO100_PART)
    for make in (make_cylinder, make_cube, make_sphere, make_duck, make_nut, make_mechanical_part):
        make(out)


def run(args) -> int:
    if args.what == "objects":
        make_objects(args.out or SCENES_DIR / "objects")
        return 0
    stage = args.out or SCENES_DIR / "task.usda" if args.what == "stage" else (args.out or SCENES_DIR) / "task.usda"
    if args.what == "all":
        make_objects(stage.parent / "objects")
    stage.parent.mkdir(parents=True, exist_ok=True)
    make_stage(stage, args.object, args.camera_eye, args.camera_target, args.camera_vfov)
    print(f"wrote {stage}")
    return 0
