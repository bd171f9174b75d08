"""Check a task stage: :func:`validate_stage` lists one line per problem (units, camera, light, table,
robot, object and every physics value and transform); ``wgps inspect`` prints them and
:func:`~wgps.scene.stage.load_task` refuses a stage that has any. The loader runs the per-prim checks
here (camera, light, object, physics values) on what it reads, too.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import trimesh
from pxr import UsdGeom, UsdPhysics

from wgps.errors import WgpsError
from wgps.scene import objects
from wgps.scene.prims import (
    OBJECT_PRIM,
    ROBOT_PRIM,
    SceneError,
    as_number,
    collider_mesh,
    find_role,
    object_geometry,
    positive_attr,
    stage_cameras,
    stage_lights,
    table_range,
    world_matrix,
)
from wgps.scene.robot import find_package_urdf

#: The widest vertical field of view a task camera may have [deg]: towards 180 a perspective image
#: degenerates (a focal length near zero), and the renderer's projection with it.
MAX_VERTICAL_FOV_DEG = 170.0

_NON_FINITE = "{} has a non-finite transform (check its xformOps)"


def _pose_problem(prim, what: str) -> str | None:
    """Why ``prim``'s world transform cannot be used as a pose: not finite, or not a rotation and a
    translation (scale, shear or a mirror)."""
    m = world_matrix(prim)
    if not np.isfinite(m).all():
        return _NON_FINITE.format(prim.GetPath())
    r = m[:3, :3]
    if np.abs(r.T @ r - np.eye(3)).max() > 1e-4 or np.linalg.det(r) <= 0 or np.abs(m[3] - [0, 0, 0, 1]).max() > 1e-9:
        return (
            f"{what} {prim.GetPath()}: its transform must be a rotation and a translation "
            "(no scale, shear or mirror); remove the scaling xformOps"
        )
    return None


def camera_problems(prim) -> list[str]:
    """Problems of one ``UsdGeom.Camera``: every attribute wgps reads or relies on."""
    cam = UsdGeom.Camera(prim)
    path = prim.GetPath()
    problems = []
    projection = cam.GetProjectionAttr().Get()
    if projection != UsdGeom.Tokens.perspective:
        problems.append(f"camera {path}: projection is {projection!r}, wgps renders perspective cameras only")
    values = {}
    for name in ("focalLength", "horizontalAperture", "verticalAperture"):
        values[name], problem = positive_attr(prim, name, "mm")
        if problem:
            problems.append(f"camera {problem}")
    if values["focalLength"] and values["verticalAperture"]:
        fov_deg = math.degrees(2.0 * math.atan(0.5 * values["verticalAperture"] / values["focalLength"]))
        if not fov_deg < MAX_VERTICAL_FOV_DEG:
            problems.append(
                f"camera {path}: vertical field of view {fov_deg:.4g} degrees (from verticalAperture "
                f"{values['verticalAperture']:.4g} mm over focalLength {values['focalLength']:.4g} mm); a "
                f"perspective view needs under {MAX_VERTICAL_FOV_DEG:g}"
            )
    clip = cam.GetClippingRangeAttr().Get()
    near, far = (tuple(clip) + (None, None))[:2] if clip is not None else (None, None)
    if not (
        as_number(near) is not None
        and as_number(far) is not None
        and math.isfinite(near)
        and math.isfinite(far)
        and 0 < near < far
    ):
        problems.append(f"camera {path}.clippingRange = {clip}: needs 0 < near < far, finite [m]")
    res = prim.GetAttribute("wgps:resolution")
    if res and res.HasAuthoredValue():
        value = res.Get()
        wh = tuple(value) if value is not None and hasattr(value, "__len__") else ()
        if len(wh) != 2 or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 8 for v in wh):
            problems.append(
                f"camera {path}.wgps:resolution = {objects.shorten(str(value), 80)}: must be two integers >= 8 "
                "(custom int2 wgps:resolution = (width, height))"
            )
        elif values["horizontalAperture"] and values["verticalAperture"]:
            aperture = values["horizontalAperture"] / values["verticalAperture"]
            if abs(aperture / (wh[0] / wh[1]) - 1.0) > 0.01:
                problems.append(
                    f"camera {path}: aperture aspect {aperture:.4g} (horizontalAperture / verticalAperture) "
                    f"differs from the resolution's {wh[0]}x{wh[1]} ({wh[0] / wh[1]:.4g}); images would be "
                    "stretched: make them agree"
                )
    elif res:
        problems.append(f"camera {path}.wgps:resolution is declared without a value")
    problem = _pose_problem(prim, "camera")
    if problem:
        problems.append(problem)
    return problems


def light_problems(prim) -> list[str]:
    m = world_matrix(prim)
    if not np.isfinite(m).all():
        return [_NON_FINITE.format(prim.GetPath())]
    if np.linalg.norm(m[:3, :3] @ np.array([0.0, 0.0, -1.0])) < 1e-9:
        return [f"light {prim.GetPath()}: its transform maps the light's direction (-Z) to zero; fix its xformOps"]
    return []


#: Physics attributes with a sign rule (besides being finite): name -> (lowest, highest, unit).
_PHYSICS_RANGES = {
    "physics:mass": (0.0, math.inf, "kg"),
    "physics:density": (0.0, math.inf, "kg/m^3"),
    "physics:staticFriction": (0.0, math.inf, ""),
    "physics:dynamicFriction": (0.0, math.inf, ""),
    "physics:restitution": (0.0, 1.0, ""),
    "physics:gravityMagnitude": (0.0, math.inf, "m/s^2"),
    "physics:diagonalInertia": (0.0, math.inf, "kg m^2"),
}


def physics_problems(prims) -> list[str]:
    """Every authored ``physics:`` / ``newton:`` number of ``prims`` finite, and in range where it has one."""
    problems = []
    for prim in prims:
        for attr in prim.GetAuthoredAttributes():
            name = attr.GetName()
            if not name.startswith(("physics:", "newton:")):
                continue
            if name == "physics:mass" and prim.GetPath() == OBJECT_PRIM:
                continue  # the object's mass has its own, narrower rule (objects.mass_problem)
            value = attr.Get()
            if value is None or isinstance(value, (str, bool)):
                continue
            try:
                arr = np.asarray(value, dtype=np.float64)
            except (TypeError, ValueError):
                continue
            where = f"{prim.GetPath()}.{name} = {objects.shorten(str(value), 80)}"
            if not np.isfinite(arr).all():
                problems.append(f"{where}: must be finite")
                continue
            lo, hi, unit = _PHYSICS_RANGES.get(name, (-math.inf, math.inf, ""))
            if arr.size and (arr.min() < lo or arr.max() > hi):
                span = f">= {lo:g}" if hi == math.inf else f"in {lo:g}-{hi:g}"
                problems.append(f"{where}: must be {span}{f' [{unit}]' if unit else ''}")
            if name == "physics:gravityDirection" and arr.size == 3 and np.linalg.norm(arr) == 0:
                problems.append(f"{where}: must not be zero (e.g. (0, 0, -1))")
    return problems


def transform_problems(stage) -> tuple[list[str], bool]:
    """A non-finite world transform, on the topmost prim that has one (its descendants inherit it);
    and whether USD can evaluate every transform (an xformOp of the wrong value type raises in pxr,
    wherever a transform or a bound is computed, so the other checks cannot run)."""
    bad, problems, evaluable = set(), [], True
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Xformable):
            continue
        try:
            finite = np.isfinite(world_matrix(prim)).all()
            problem = _NON_FINITE.format(prim.GetPath())
        except Exception as exc:  # noqa: BLE001 -- pxr raises Tf.ErrorException with its reason
            finite, evaluable = False, False
            reason = objects.usd_error_text(exc).removesuffix(" Returning identity matrix.")  # it does not
            problem = f"{prim.GetPath()}: USD cannot evaluate its transform: {reason}"
        if not finite:
            bad.add(prim.GetPath())
            if prim.GetPath().GetParentPath() not in bad:
                problems.append(problem)
    return problems, evaluable


def object_problems(stage, what: str) -> tuple[list[str], trimesh.Trimesh | None, float]:
    """Problems of the object at :data:`OBJECT_PRIM` (placement, geometry, size, mass), its mesh and mass."""
    obj = stage.GetPrimAtPath(OBJECT_PRIM)
    if not obj or not obj.IsValid():
        return [f"no object prim at {OBJECT_PRIM}"], None, 0.0
    problems = []
    if not obj.HasAPI(UsdPhysics.RigidBodyAPI):
        problems.append(f"{what} is not a rigid body (UsdPhysics.RigidBodyAPI); does its reference resolve?")
    problem = _pose_problem(obj, "object placement")
    if problem:
        problems.append(problem)
        return problems, None, 0.0
    try:
        mesh, mass = object_geometry(stage)
    except SceneError as exc:
        problems.append(f"{what}: {exc}")
        return problems, None, 0.0
    problem = objects.size_problem(mesh.vertices, what)
    if problem:
        problems.append(problem)
    if not obj.HasAPI(UsdPhysics.MassAPI) or not UsdPhysics.MassAPI(obj).GetMassAttr().HasAuthoredValue():
        problems.append(f"{what} has no mass (UsdPhysics.MassAPI physics:mass [kg] on {OBJECT_PRIM})")
    else:
        problem = objects.mass_problem(UsdPhysics.MassAPI(obj).GetMassAttr().Get(), what)
        if problem:
            problems.append(problem)
    return problems, mesh, mass


def validate_stage(stage, path: Path | str = "") -> list[str]:
    """One line per problem: units, camera, light, table, robot, object (geometry, size, mass) and
    every physics value (masses, friction, restitution, gravity) and transform, each finite and in range."""
    problems = []
    mpu = UsdGeom.GetStageMetersPerUnit(stage)
    if not abs(mpu - 1.0) <= 1e-9:
        problems.append(f"metersPerUnit is {mpu}, wgps scenes are authored in metres (1.0)")
    kpu = UsdPhysics.GetStageKilogramsPerUnit(stage)
    if not abs(kpu - 1.0) <= 1e-9:
        problems.append(f"kilogramsPerUnit is {kpu}, wgps scenes are authored in kilograms (1.0)")
    if UsdGeom.GetStageUpAxis(stage) != UsdGeom.Tokens.z:
        problems.append("upAxis must be Z")
    unevaluable, evaluable = transform_problems(stage)
    problems += unevaluable
    if not evaluable:
        return problems
    cams = stage_cameras(stage)
    if not cams:
        problems.append("no camera (UsdGeom.Camera)")
    elif len(cams) > 1:
        problems.append(
            f"{len(cams)} cameras ({', '.join(str(c.GetPath()) for c in cams)}): a task stage has exactly one"
        )
    for cam in cams:
        problems += camera_problems(cam)
    for light in stage_lights(stage):
        problems += light_problems(light)
    table = find_role(stage, "table")
    if table is None:
        problems.append('no table (a prim with wgps:role = "table")')
    else:
        if not table.HasAPI(UsdPhysics.CollisionAPI):
            problems.append(f"table {table.GetPath()} has no collider (UsdPhysics.CollisionAPI)")
        try:
            if table.HasAPI(UsdPhysics.CollisionAPI):
                with np.errstate(all="ignore"):
                    collider_mesh(table)
        except SceneError as exc:
            problems.append(f"table: {exc}")
        lo, hi = table_range(table)
        if not (np.isfinite(lo).all() and np.isfinite(hi).all() and (hi - lo).min() > 0):
            problems.append(
                f"table {table.GetPath()}: its bounds {lo.tolist()}-{hi.tolist()} are empty, flat or not finite "
                "(check its size and xformOps)"
            )
    robot = stage.GetPrimAtPath(ROBOT_PRIM)
    if not robot or not robot.IsValid():
        problems.append(f"no robot prim at {ROBOT_PRIM}")
    else:
        uri = robot.GetAttribute("wgps:robot:urdf")
        if not uri or not isinstance(uri.Get(), str) or not uri.Get():
            problems.append(f"{ROBOT_PRIM} has no wgps:robot:urdf reference")
        else:
            try:
                find_package_urdf(uri.Get())
            except WgpsError as exc:
                problems.append(str(exc))
        q0 = robot.GetAttribute("wgps:robot:initialJointPositions")
        value = q0.Get() if q0 else None
        try:
            q = np.asarray(value, dtype=np.float64).reshape(-1) if value is not None else np.zeros(0)
        except (TypeError, ValueError):
            q = np.zeros(0)
        if len(q) != 7 or not np.isfinite(q).all():
            problems.append(
                f"{ROBOT_PRIM} needs wgps:robot:initialJointPositions with 7 finite values [rad], "
                f"got {objects.shorten(str(value), 120)}"
            )
        problem = _pose_problem(robot, "robot base")
        if problem:
            problems.append(problem)
    obj_problems, _, _ = object_problems(stage, f"object {OBJECT_PRIM}")
    problems += obj_problems
    problems += physics_problems(stage.Traverse())
    return list(dict.fromkeys(problems))
