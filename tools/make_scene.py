"""Author the task stage ``scenes/task.usda``: table, camera, light, Baxter reference, object placement.

    python tools/make_scene.py [--out scenes/task.usda] [--object cylinder]
                               [--camera-eye X,Y,Z] [--camera-target X,Y,Z] [--camera-vfov DEG]

The camera arguments author another fixed view (a policy is evaluated only under the view it was
trained on; ``policy.pt`` records it).

The robot is *referenced*, not converted: ``/World/Robot`` carries the URI of Baxter's URDF in the
example-robot-data package (``wgps:robot:urdf``) and its base pose; wgps cuts the right arm out of
that URDF and adds it with ``ModelBuilder.add_urdf`` at load time. That keeps the robot's
inertias, limits and meshes exactly those of the installed package instead of a second copy.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdPhysics, UsdShade, Vt

ROOT = Path(__file__).resolve().parent.parent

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
    stage.GetRootLayer().Save()


def _point(text: str) -> tuple[float, float, float]:
    values = tuple(float(v) for v in text.split(","))
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{text!r}: needs three finite numbers x,y,z [m]")
    return values


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=ROOT / "scenes" / "task.usda")
    parser.add_argument("--object", default="cylinder", help="object file in scenes/objects (without .usda)")
    parser.add_argument("--camera-eye", type=_point, default=CAMERA_EYE, help="camera position x,y,z [m]")
    parser.add_argument("--camera-target", type=_point, default=CAMERA_TARGET, help="point it looks at x,y,z [m]")
    parser.add_argument("--camera-vfov", type=float, default=CAMERA_VFOV_DEG, help="vertical field of view [deg]")
    args = parser.parse_args()
    make_stage(args.out, args.object, args.camera_eye, args.camera_target, args.camera_vfov)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
