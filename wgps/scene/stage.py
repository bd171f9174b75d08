"""Read a task stage (USD) into what the world needs, and check it.

A task stage (see ``tools/make_scene.py``) holds a static table collider (``wgps:role = "table"``),
a ``UsdGeom.Camera`` (``wgps:resolution``), a distant light, ``/World/Robot`` (a reference to
Baxter's URDF: ``wgps:robot:urdf``, its base pose and initial joint positions) and
``/World/Object``, a reference to one object file placed on the table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from wgps.config import SceneConfig, resolve_path
from wgps.errors import WgpsError
from wgps.scene import objects

OBJECT_PRIM = "/World/Object"
ROBOT_PRIM = "/World/Robot"


class SceneError(WgpsError):
    """The USD stage is missing, unreadable or incomplete."""


@dataclass
class CameraSpec:
    """The fixed camera: pose, intrinsics and image size."""

    camera_to_world: np.ndarray
    """[4, 4] pose; the camera looks along its local -Z with +Y up (USD convention)."""
    vertical_fov: float
    """Vertical field of view [rad]."""
    width: int
    height: int
    prim_path: str


@dataclass
class TaskScene:
    """Everything read off a task stage, with the configured object substituted."""

    path: Path
    stage: object  # pxr.Usd.Stage, composed, with the object reference edited in its session layer
    robot_urdf: str
    robot_base: np.ndarray
    """[4, 4] pose of Baxter's base frame in the world."""
    initial_q: np.ndarray
    """[7] initial arm joint positions [rad] (the configuration the grasp routine returns to)."""
    table_top_z: float
    """Height of the table's top face [m]."""
    table_prim: str
    camera: CameraSpec
    light_direction: np.ndarray
    """[3] unit direction the distant light shines along (world frame)."""
    object_name: str
    object_source: str
    object_placement: np.ndarray
    """[4, 4] pose of the object frame (bottom centre) as placed in the stage."""
    object_mesh: trimesh.Trimesh
    """The object's collision geometry in its own frame [m]."""
    object_mass: float
    warnings: list[str] = field(default_factory=list)


def _open_stage(path: Path):
    from pxr import Sdf, Usd

    if not path.is_file():
        raise SceneError(f"USD stage not found: {path}")
    try:
        layer = Sdf.Layer.FindOrOpen(str(path))
    except Exception as exc:  # noqa: BLE001 -- pxr raises Tf.ErrorException with multi-line text
        raise SceneError(f"cannot parse USD file {path}: {str(exc).strip().splitlines()[-1]}") from None
    if layer is None:
        raise SceneError(f"cannot parse USD file {path}")
    layer.Reload()
    return Usd.Stage.Open(layer)


def _matrix(prim) -> np.ndarray:
    from pxr import Usd, UsdGeom

    m = UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default())
    return np.array(m, dtype=np.float64).T  # USD stores row vectors: transpose to column convention


def _relative(prim, ancestor) -> np.ndarray:
    return np.linalg.inv(_matrix(ancestor)) @ _matrix(prim)


def _find_role(stage, role: str):
    for prim in stage.Traverse():
        attr = prim.GetAttribute("wgps:role")
        if attr and attr.Get() == role:
            return prim
    return None


def _camera(stage) -> CameraSpec | None:
    from pxr import UsdGeom

    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Camera):
            cam = UsdGeom.Camera(prim)
            focal = cam.GetFocalLengthAttr().Get()
            vap = cam.GetVerticalApertureAttr().Get()
            res = prim.GetAttribute("wgps:resolution")
            w, h = tuple(res.Get()) if res and res.Get() is not None else (150, 150)
            return CameraSpec(_matrix(prim), 2.0 * math.atan(0.5 * vap / focal), int(w), int(h), str(prim.GetPath()))
    return None


def _light_direction(stage) -> np.ndarray:
    from pxr import UsdLux

    for prim in stage.Traverse():
        if prim.IsA(UsdLux.DistantLight):
            d = _matrix(prim)[:3, :3] @ np.array([0.0, 0.0, -1.0])
            return d / np.linalg.norm(d)
    return np.array([-1.0, 1.0, -1.0]) / math.sqrt(3.0)


def object_geometry(stage, root_path: str = OBJECT_PRIM) -> tuple[trimesh.Trimesh, float]:
    """Collision geometry (in the frame of ``root_path``) and mass of an object prim."""
    from pxr import Usd, UsdGeom, UsdPhysics

    root = stage.GetPrimAtPath(root_path)
    if not root or not root.IsValid():
        raise SceneError(f"the stage has no object prim at {root_path}")
    parts = []
    for prim in Usd.PrimRange(root):
        if not prim.HasAPI(UsdPhysics.CollisionAPI):
            continue
        local = _relative(prim, root)
        if prim.IsA(UsdGeom.Cube):
            s = UsdGeom.Cube(prim).GetSizeAttr().Get()
            m = trimesh.creation.box(extents=(s, s, s))
        elif prim.IsA(UsdGeom.Sphere):
            m = trimesh.creation.icosphere(subdivisions=3, radius=UsdGeom.Sphere(prim).GetRadiusAttr().Get())
        elif prim.IsA(UsdGeom.Cylinder):
            c = UsdGeom.Cylinder(prim)
            m = trimesh.creation.cylinder(radius=c.GetRadiusAttr().Get(), height=c.GetHeightAttr().Get(), sections=48)
            axis = c.GetAxisAttr().Get()
            if axis == "X":
                m.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [0, 1, 0]))
            elif axis == "Y":
                m.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [1, 0, 0]))
        elif prim.IsA(UsdGeom.Mesh):
            mesh = UsdGeom.Mesh(prim)
            pts = np.asarray(mesh.GetPointsAttr().Get(), dtype=np.float64)
            counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get())
            idx = np.asarray(mesh.GetFaceVertexIndicesAttr().Get())
            if len(pts) == 0 or len(counts) == 0:
                raise SceneError(f"{prim.GetPath()}: mesh has no points or faces")
            faces = objects.triangulate(counts, idx)
            m = trimesh.Trimesh(pts, faces, process=True)
        else:
            continue
        m.apply_transform(local)
        parts.append(m)
    if not parts:
        raise SceneError(f"{root_path} has no collider (UsdPhysics.CollisionAPI on a Cube, Sphere, Cylinder or Mesh)")
    mass_attr = UsdPhysics.MassAPI(root).GetMassAttr() if root.HasAPI(UsdPhysics.MassAPI) else None
    mass = float(mass_attr.Get()) if mass_attr and mass_attr.Get() else 0.0
    return trimesh.util.concatenate(parts), mass


def _substitute_object(stage, scene_cfg: SceneConfig) -> tuple[str, str]:
    """Point /World/Object at the configured object (in the session layer: the file is untouched)."""
    from pxr import Sdf

    prim = stage.GetPrimAtPath(OBJECT_PRIM)
    if not prim or not prim.IsValid():
        raise SceneError(f"the stage has no {OBJECT_PRIM} prim")
    if not scene_cfg.object:
        refs = prim.GetPrimStack()
        for spec in refs:
            items = spec.referenceList.GetAddedOrExplicitItems()
            if items:
                asset = items[0].assetPath
                return Path(asset).stem, asset
        return "object", "(inline)"
    name, layer_id = objects.resolve_object(scene_cfg.object, scene_cfg.object_scale, scene_cfg.object_mass)
    stage.SetEditTarget(stage.GetSessionLayer())
    prim = stage.OverridePrim(OBJECT_PRIM)
    prim.GetReferences().SetReferences([Sdf.Reference(layer_id)])
    return name, scene_cfg.object


def load_task(scene_cfg: SceneConfig) -> TaskScene:
    """Open and read the configured task stage; raises :class:`SceneError` naming what is wrong."""
    from pxr import UsdGeom

    path = resolve_path(scene_cfg.stage)
    stage = _open_stage(path)
    problems = validate_stage(stage, path)
    if problems:
        raise SceneError(f"{path}: " + "; ".join(problems))
    object_name, object_source = _substitute_object(stage, scene_cfg)
    mesh, mass = object_geometry(stage)
    if mass <= 0:
        raise SceneError(f"object {object_source!r} has no positive mass (UsdPhysics.MassAPI mass)")

    robot = stage.GetPrimAtPath(ROBOT_PRIM)
    initial_q = np.asarray(robot.GetAttribute("wgps:robot:initialJointPositions").Get(), dtype=np.float64)
    table = _find_role(stage, "table")
    bbox = UsdGeom.Imageable(table).ComputeWorldBound(0, UsdGeom.Tokens.default_).ComputeAlignedRange()
    return TaskScene(
        path=path,
        stage=stage,
        robot_urdf=robot.GetAttribute("wgps:robot:urdf").Get(),
        robot_base=_matrix(robot),
        initial_q=initial_q,
        table_top_z=float(bbox.GetMax()[2]),
        table_prim=str(table.GetPath()),
        camera=_camera(stage),
        light_direction=_light_direction(stage),
        object_name=object_name,
        object_source=object_source,
        object_placement=_matrix(stage.GetPrimAtPath(OBJECT_PRIM)),
        object_mesh=mesh,
        object_mass=mass,
    )


def validate_stage(stage, path: Path | str = "") -> list[str]:
    """One line per problem: camera, table, object collider, robot reference, units, masses."""
    from pxr import UsdGeom, UsdPhysics

    from wgps.scene.robot import find_package_urdf

    problems = []
    mpu = UsdGeom.GetStageMetersPerUnit(stage)
    if abs(mpu - 1.0) > 1e-9:
        problems.append(f"metersPerUnit is {mpu}, wgps scenes are authored in metres (1.0)")
    if UsdGeom.GetStageUpAxis(stage) != UsdGeom.Tokens.z:
        problems.append("upAxis must be Z")
    cam = _camera(stage)
    if cam is None:
        problems.append("no camera (UsdGeom.Camera)")
    table = _find_role(stage, "table")
    if table is None:
        problems.append('no table (a prim with wgps:role = "table")')
    elif not table.HasAPI(UsdPhysics.CollisionAPI):
        problems.append(f"table {table.GetPath()} has no collider (UsdPhysics.CollisionAPI)")
    robot = stage.GetPrimAtPath(ROBOT_PRIM)
    if not robot or not robot.IsValid():
        problems.append(f"no robot prim at {ROBOT_PRIM}")
    else:
        uri = robot.GetAttribute("wgps:robot:urdf")
        if not uri or not uri.Get():
            problems.append(f"{ROBOT_PRIM} has no wgps:robot:urdf reference")
        else:
            try:
                find_package_urdf(uri.Get())
            except WgpsError as exc:
                problems.append(str(exc))
        q0 = robot.GetAttribute("wgps:robot:initialJointPositions")
        if not q0 or q0.Get() is None or len(q0.Get()) != 7:
            problems.append(f"{ROBOT_PRIM} needs wgps:robot:initialJointPositions with 7 values")
    obj = stage.GetPrimAtPath(OBJECT_PRIM)
    if not obj or not obj.IsValid():
        problems.append(f"no object prim at {OBJECT_PRIM}")
    else:
        if not obj.HasAPI(UsdPhysics.RigidBodyAPI):
            problems.append(
                f"object {OBJECT_PRIM} is not a rigid body (UsdPhysics.RigidBodyAPI); does its reference resolve?"
            )
        try:
            mesh, mass = object_geometry(stage)
            if not 0.005 <= mass <= 2.0:
                problems.append(f"object mass {mass} kg is outside 0.005-2 kg (units?)")
            ext = mesh.extents
            if ext.max() > 0.5 or ext.min() < 0.005:
                problems.append(f"object extents {np.round(ext, 4).tolist()} m are implausible (units?)")
        except SceneError as exc:
            problems.append(str(exc))
    for prim in stage.Traverse():
        if prim.HasAPI(UsdPhysics.MassAPI):
            m = UsdPhysics.MassAPI(prim).GetMassAttr().Get()
            if m is not None and m < 0:
                problems.append(f"{prim.GetPath()} has negative mass {m}")
    return problems
