"""Read a task stage (USD) into what the world needs: :func:`load_task`, checked by
:func:`~wgps.scene.validate.validate_stage` first.

A task stage (see ``wgps scenes stage``) holds a static table collider (``wgps:role = "table"``),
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
from pxr import Sdf, Usd

from wgps.config import SceneConfig, resolve_path
from wgps.scene import objects
from wgps.scene.prims import (
    OBJECT_PRIM,
    ROBOT_PRIM,
    SceneError,
    find_role,
    stage_cameras,
    stage_lights,
    table_range,
    world_matrix,
)
from wgps.scene.validate import (
    camera_problems,
    light_problems,
    object_problems,
    physics_problems,
    transform_problems,
    validate_stage,
)


@dataclass
class CameraSpec:
    """The fixed camera: pose, intrinsics and image size."""

    camera_to_world: np.ndarray
    """[4, 4] pose; the camera looks along its local -Z with +Y up (USD convention)."""
    vertical_fov: float
    """Vertical field of view [rad]."""
    width: int | None
    """Image width [px] the stage declares (``wgps:resolution``); None: not declared (the config's is used)."""
    height: int | None
    prim_path: str

    def in_view(self, points: np.ndarray, aspect: float = 1.0) -> np.ndarray:
        """[...] bool: which of ``points`` [..., 3] (world [m]) project inside the image of width / height
        ``aspect``, in front of the camera (occlusion is not considered)."""
        world_to_camera = np.linalg.inv(self.camera_to_world)
        p = np.asarray(points, dtype=np.float64) @ world_to_camera[:3, :3].T + world_to_camera[:3, 3]
        depth = -p[..., 2]
        half_height = math.tan(0.5 * self.vertical_fov) * np.maximum(depth, 1e-9)
        return (depth > 0) & (np.abs(p[..., 1]) < half_height) & (np.abs(p[..., 0]) < aspect * half_height)

    def view(self) -> dict:
        """What makes the images: the [4, 4] camera-to-world pose (translation in the last column) and the
        vertical field of view [deg]; a policy records it (``policy.pt``) and runs only under the same."""
        return {
            "camera_to_world": np.round(self.camera_to_world, 6).tolist(),
            "vertical_fov_deg": round(math.degrees(self.vertical_fov), 4),
        }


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
    """Parse ``path`` and every USD file it references (so a syntax error names its file, line and
    column), then compose the stage."""
    if not path.is_file():
        raise SceneError(f"USD stage not found: {path}")
    layer = objects.open_usd_layer(path, SceneError)
    _open_dependencies(layer, set())
    try:
        return Usd.Stage.Open(layer)
    except Exception as exc:  # noqa: BLE001 -- pxr raises Tf.ErrorException with the parser's text
        raise SceneError(f"cannot compose USD stage {path}: {objects.usd_error_text(exc)}") from None


def _open_dependencies(layer, seen: set[str]) -> None:
    """Parse the USD files ``layer`` references, sublayers or payloads (recursively)."""
    for asset in layer.GetCompositionAssetDependencies():
        resolved = layer.ComputeAbsolutePath(asset)
        if not resolved or resolved in seen or "://" in asset:
            continue
        seen.add(resolved)
        if Path(resolved).suffix.lower() not in objects.USD_SUFFIXES:
            continue
        if not Path(resolved).is_file():
            where = layer.realPath or layer.identifier
            raise SceneError(f"{where}: referenced USD file @{asset}@ not found ({resolved})")
        _open_dependencies(objects.open_usd_layer(Path(resolved), SceneError), seen)


def _camera(stage) -> CameraSpec | None:
    cams = stage_cameras(stage)
    if not cams:
        return None
    prim = cams[0]
    problems = camera_problems(prim)
    if problems:
        raise SceneError("; ".join(problems))
    focal = prim.GetAttribute("focalLength").Get()
    vap = prim.GetAttribute("verticalAperture").Get()
    res = prim.GetAttribute("wgps:resolution")
    w, h = tuple(res.Get()) if res and res.HasAuthoredValue() else (None, None)
    return CameraSpec(world_matrix(prim), 2.0 * math.atan(0.5 * vap / focal), w, h, str(prim.GetPath()))


def _light_direction(stage) -> np.ndarray:
    for prim in stage_lights(stage):
        if light_problems(prim):
            raise SceneError("; ".join(light_problems(prim)))
        d = world_matrix(prim)[:3, :3] @ np.array([0.0, 0.0, -1.0])
        return d / np.linalg.norm(d)
    return np.array([-1.0, 1.0, -1.0]) / math.sqrt(3.0)


def _substitute_object(stage, scene_cfg: SceneConfig) -> tuple[str, str]:
    """Point /World/Object at the configured object (in the session layer: the file is untouched)."""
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
    if Path(layer_id).is_file():  # a USD object file: parse what it references, too
        _open_dependencies(objects.open_usd_layer(Path(layer_id), SceneError, "USD object file"), set())
    stage.SetEditTarget(stage.GetSessionLayer())
    prim = stage.OverridePrim(OBJECT_PRIM)
    prim.GetReferences().SetReferences([Sdf.Reference(layer_id)])
    return name, scene_cfg.object


def load_task(scene_cfg: SceneConfig) -> TaskScene:
    """Open and read the configured task stage; raises :class:`SceneError` naming what is wrong."""
    path = resolve_path(scene_cfg.stage)
    stage = _open_stage(path)
    problems = validate_stage(stage, path)
    if problems:
        raise SceneError(f"{path}: " + "; ".join(problems))
    object_name, object_source = _substitute_object(stage, scene_cfg)
    # The substituted object is checked as the stage's own object was: its transforms first (an xformOp of
    # the wrong value type raises in pxr wherever a transform is computed).
    what = f"object {object_source}"
    problems, evaluable = transform_problems(stage)
    if not evaluable:
        raise SceneError(f"{what}: " + "; ".join(problems))
    problems, mesh, mass = object_problems(stage, what)
    problems += [f"{what}: {p}" for p in physics_problems(Usd.PrimRange(stage.GetPrimAtPath(OBJECT_PRIM)))]
    if problems:
        raise SceneError("; ".join(problems))

    robot = stage.GetPrimAtPath(ROBOT_PRIM)
    initial_q = np.asarray(robot.GetAttribute("wgps:robot:initialJointPositions").Get(), dtype=np.float64)
    table = find_role(stage, "table")
    return TaskScene(
        path=path,
        stage=stage,
        robot_urdf=robot.GetAttribute("wgps:robot:urdf").Get(),
        robot_base=world_matrix(robot),
        initial_q=initial_q,
        table_top_z=float(table_range(table)[1][2]),
        table_prim=str(table.GetPath()),
        camera=_camera(stage),
        light_direction=_light_direction(stage),
        object_name=object_name,
        object_source=object_source,
        object_placement=world_matrix(stage.GetPrimAtPath(OBJECT_PRIM)),
        object_mesh=mesh,
        object_mass=mass,
    )
