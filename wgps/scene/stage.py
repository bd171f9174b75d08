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
#: The widest vertical field of view a task camera may have [deg]: towards 180 a perspective image
#: degenerates (a focal length near zero), and the renderer's projection with it.
MAX_VERTICAL_FOV_DEG = 170.0


class SceneError(WgpsError):
    """The USD stage is missing, unreadable or incomplete."""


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
    from pxr import Usd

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


# -- checks of the values the project reads ------------------------------------------------------


def _number(value) -> float | None:
    """``value`` as a float, or None when it is not a plain number."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    return float(value)


def _positive(prim, name: str, unit: str) -> tuple[float | None, str | None]:
    """An attribute that must be a finite number > 0: (value, None) or (None, problem)."""
    attr = prim.GetAttribute(name)
    value = _number(attr.Get()) if attr else None
    if value is None or not math.isfinite(value) or value <= 0:
        shown = objects.shorten(str(attr.Get() if attr else None), 80)
        return None, f"{prim.GetPath()}.{name} = {shown}: must be a finite number > 0 [{unit}]"
    return value, None


_NON_FINITE = "{} has a non-finite transform (check its xformOps)"


def _pose_problem(prim, what: str) -> str | None:
    """Why ``prim``'s world transform cannot be used as a pose: not finite, or not a rotation and a
    translation (scale, shear or a mirror)."""
    m = _matrix(prim)
    if not np.isfinite(m).all():
        return _NON_FINITE.format(prim.GetPath())
    r = m[:3, :3]
    if np.abs(r.T @ r - np.eye(3)).max() > 1e-4 or np.linalg.det(r) <= 0 or np.abs(m[3] - [0, 0, 0, 1]).max() > 1e-9:
        return (
            f"{what} {prim.GetPath()}: its transform must be a rotation and a translation "
            "(no scale, shear or mirror); remove the scaling xformOps"
        )
    return None


def _camera_problems(prim) -> list[str]:
    """Problems of one ``UsdGeom.Camera``: every attribute wgps reads or relies on."""
    from pxr import UsdGeom

    cam = UsdGeom.Camera(prim)
    path = prim.GetPath()
    problems = []
    projection = cam.GetProjectionAttr().Get()
    if projection != UsdGeom.Tokens.perspective:
        problems.append(f"camera {path}: projection is {projection!r}, wgps renders perspective cameras only")
    values = {}
    for name in ("focalLength", "horizontalAperture", "verticalAperture"):
        values[name], problem = _positive(prim, name, "mm")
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
        _number(near) is not None
        and _number(far) is not None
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


def _cameras(stage) -> list:
    from pxr import UsdGeom

    return [prim for prim in stage.Traverse() if prim.IsA(UsdGeom.Camera)]


def _camera(stage) -> CameraSpec | None:
    cams = _cameras(stage)
    if not cams:
        return None
    prim = cams[0]
    problems = _camera_problems(prim)
    if problems:
        raise SceneError("; ".join(problems))
    focal = prim.GetAttribute("focalLength").Get()
    vap = prim.GetAttribute("verticalAperture").Get()
    res = prim.GetAttribute("wgps:resolution")
    w, h = tuple(res.Get()) if res and res.HasAuthoredValue() else (None, None)
    return CameraSpec(_matrix(prim), 2.0 * math.atan(0.5 * vap / focal), w, h, str(prim.GetPath()))


def _lights(stage) -> list:
    from pxr import UsdLux

    return [prim for prim in stage.Traverse() if prim.IsA(UsdLux.DistantLight)]


def _light_problems(prim) -> list[str]:
    m = _matrix(prim)
    if not np.isfinite(m).all():
        return [_NON_FINITE.format(prim.GetPath())]
    if np.linalg.norm(m[:3, :3] @ np.array([0.0, 0.0, -1.0])) < 1e-9:
        return [f"light {prim.GetPath()}: its transform maps the light's direction (-Z) to zero; fix its xformOps"]
    return []


def _light_direction(stage) -> np.ndarray:
    for prim in _lights(stage):
        if _light_problems(prim):
            raise SceneError("; ".join(_light_problems(prim)))
        d = _matrix(prim)[:3, :3] @ np.array([0.0, 0.0, -1.0])
        return d / np.linalg.norm(d)
    return np.array([-1.0, 1.0, -1.0]) / math.sqrt(3.0)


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


def _physics_problems(prims) -> list[str]:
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


def _transform_problems(stage) -> tuple[list[str], bool]:
    """A non-finite world transform, on the topmost prim that has one (its descendants inherit it);
    and whether USD can evaluate every transform (an xformOp of the wrong value type raises in pxr,
    wherever a transform or a bound is computed, so the other checks cannot run)."""
    from pxr import UsdGeom

    bad, problems, evaluable = set(), [], True
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Xformable):
            continue
        try:
            finite = np.isfinite(_matrix(prim)).all()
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


def _collider_mesh(prim) -> trimesh.Trimesh | None:
    """The collision geometry of one collider prim in its own frame (None: a type wgps does not read)."""
    from pxr import UsdGeom

    if prim.IsA(UsdGeom.Cube):
        s, problem = _positive(prim, "size", "m")
        if problem:
            raise SceneError(problem)
        return trimesh.creation.box(extents=(s, s, s))
    if prim.IsA(UsdGeom.Sphere):
        r, problem = _positive(prim, "radius", "m")
        if problem:
            raise SceneError(problem)
        return trimesh.creation.icosphere(subdivisions=3, radius=r)
    if prim.IsA(UsdGeom.Cylinder):
        r, problem = _positive(prim, "radius", "m")
        h, problem2 = _positive(prim, "height", "m")
        if problem or problem2:
            raise SceneError(problem or problem2)
        m = trimesh.creation.cylinder(radius=r, height=h, sections=48)
        axis = UsdGeom.Cylinder(prim).GetAxisAttr().Get()
        if axis == "X":
            m.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [0, 1, 0]))
        elif axis == "Y":
            m.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [1, 0, 0]))
        elif axis != "Z":
            raise SceneError(f"{prim.GetPath()}.axis = {axis!r}: must be X, Y or Z")
        return m
    if prim.IsA(UsdGeom.Mesh):
        mesh = UsdGeom.Mesh(prim)
        pts = mesh.GetPointsAttr().Get()
        counts = mesh.GetFaceVertexCountsAttr().Get()
        idx = mesh.GetFaceVertexIndicesAttr().Get()
        what = f"mesh {prim.GetPath()}"
        if pts is None or counts is None or idx is None or len(pts) == 0 or len(counts) == 0:
            raise SceneError(f"{what} has no points or faces")
        pts = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
        counts = np.asarray(counts, dtype=np.int64)
        idx = np.asarray(idx, dtype=np.int64)
        if counts.min() < 3 or counts.sum() != len(idx):
            raise SceneError(
                f"{what}: faceVertexCounts (each >= 3, sum {counts.sum()}) do not match the "
                f"{len(idx)} faceVertexIndices; the mesh is corrupt, re-export it"
            )
        faces = objects.triangulate(counts, idx).reshape(-1, 3)
        problem = objects.mesh_problem(pts, faces, what)
        if problem:
            raise SceneError(problem)
        return trimesh.Trimesh(pts, faces, process=True)
    return None


def object_geometry(stage, root_path: str = OBJECT_PRIM) -> tuple[trimesh.Trimesh, float]:
    """Collision geometry (in the frame of ``root_path``) and mass of an object prim.

    Every collider's values are checked first (sizes finite and > 0, meshes finite, indexing their
    points and spanning a volume); raises :class:`SceneError` naming the first bad one.
    """
    from pxr import Usd, UsdPhysics

    root = stage.GetPrimAtPath(root_path)
    if not root or not root.IsValid():
        raise SceneError(f"the stage has no object prim at {root_path}")
    root_pose = _matrix(root)
    if not np.isfinite(root_pose).all() or abs(np.linalg.det(root_pose)) < 1e-12:
        raise SceneError(f"{root_path} has a non-finite or singular transform (check its xformOps)")
    parts = []
    # Extreme sizes make trimesh warn (overflow, 0/0); the checks below judge the values it produced.
    with np.errstate(all="ignore"):
        for prim in Usd.PrimRange(root):
            if not prim.HasAPI(UsdPhysics.CollisionAPI):
                continue
            local = _relative(prim, root)
            if not np.isfinite(local).all():
                raise SceneError(f"collider {prim.GetPath()} has a non-finite transform (check its xformOps)")
            m = _collider_mesh(prim)
            if m is None:
                continue
            m.apply_transform(local)
            parts.append(m)
        if not parts:
            raise SceneError(
                f"{root_path} has no collider (UsdPhysics.CollisionAPI on a Cube, Sphere, Cylinder or Mesh)"
            )
        mesh = trimesh.util.concatenate(parts)
    if not np.isfinite(mesh.vertices).all():
        raise SceneError(
            f"{root_path}: its collision geometry is not finite (check the colliders' sizes and transforms)"
        )
    reach = float(np.abs(mesh.vertices).max())
    if reach > 2 * objects.OBJECT_SIZE_RANGE[1]:
        raise SceneError(
            f"the collision geometry of {root_path} reaches {reach:.3g} m from the object's frame, more than "
            f"{2 * objects.OBJECT_SIZE_RANGE[1]:g} m (the frame is at the object's bottom centre): check the "
            "colliders' sizes, transforms and units"
        )
    problem = objects.flat_problem(mesh.vertices, f"collision geometry of {root_path}")
    if problem:
        raise SceneError(problem)
    mass_attr = UsdPhysics.MassAPI(root).GetMassAttr() if root.HasAPI(UsdPhysics.MassAPI) else None
    value = mass_attr.Get() if mass_attr else None
    mass = float(value) if _number(value) is not None else 0.0
    return mesh, mass


def _object_problems(stage, what: str) -> tuple[list[str], trimesh.Trimesh | None, float]:
    """Problems of the object at :data:`OBJECT_PRIM` (placement, geometry, size, mass), its mesh and mass."""
    from pxr import UsdPhysics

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
    if Path(layer_id).is_file():  # a USD object file: parse what it references, too
        _open_dependencies(objects.open_usd_layer(Path(layer_id), SceneError, "USD object file"), set())
    stage.SetEditTarget(stage.GetSessionLayer())
    prim = stage.OverridePrim(OBJECT_PRIM)
    prim.GetReferences().SetReferences([Sdf.Reference(layer_id)])
    return name, scene_cfg.object


def load_task(scene_cfg: SceneConfig) -> TaskScene:
    """Open and read the configured task stage; raises :class:`SceneError` naming what is wrong."""
    from pxr import Usd

    path = resolve_path(scene_cfg.stage)
    stage = _open_stage(path)
    problems = validate_stage(stage, path)
    if problems:
        raise SceneError(f"{path}: " + "; ".join(problems))
    object_name, object_source = _substitute_object(stage, scene_cfg)
    # The substituted object is checked as the stage's own object was.
    what = f"object {object_source}"
    problems, mesh, mass = _object_problems(stage, what)
    problems += [f"{what}: {p}" for p in _physics_problems(Usd.PrimRange(stage.GetPrimAtPath(OBJECT_PRIM)))]
    if problems:
        raise SceneError("; ".join(problems))

    robot = stage.GetPrimAtPath(ROBOT_PRIM)
    initial_q = np.asarray(robot.GetAttribute("wgps:robot:initialJointPositions").Get(), dtype=np.float64)
    table = _find_role(stage, "table")
    return TaskScene(
        path=path,
        stage=stage,
        robot_urdf=robot.GetAttribute("wgps:robot:urdf").Get(),
        robot_base=_matrix(robot),
        initial_q=initial_q,
        table_top_z=float(_table_range(table)[1][2]),
        table_prim=str(table.GetPath()),
        camera=_camera(stage),
        light_direction=_light_direction(stage),
        object_name=object_name,
        object_source=object_source,
        object_placement=_matrix(stage.GetPrimAtPath(OBJECT_PRIM)),
        object_mesh=mesh,
        object_mass=mass,
    )


def _table_range(table) -> tuple[np.ndarray, np.ndarray]:
    """The table's world bounds (min, max) [m]; NaN when empty."""
    from pxr import UsdGeom

    box = UsdGeom.Imageable(table).ComputeWorldBound(0, UsdGeom.Tokens.default_).ComputeAlignedRange()
    if box.IsEmpty():
        return np.full(3, np.nan), np.full(3, np.nan)
    return np.array(box.GetMin(), dtype=np.float64), np.array(box.GetMax(), dtype=np.float64)


def validate_stage(stage, path: Path | str = "") -> list[str]:
    """One line per problem: units, camera, light, table, robot, object (geometry, size, mass) and
    every physics value (masses, friction, restitution, gravity) and transform, each finite and in range."""
    from pxr import UsdGeom, UsdPhysics

    from wgps.scene.robot import find_package_urdf

    problems = []
    mpu = UsdGeom.GetStageMetersPerUnit(stage)
    if not abs(mpu - 1.0) <= 1e-9:
        problems.append(f"metersPerUnit is {mpu}, wgps scenes are authored in metres (1.0)")
    kpu = UsdPhysics.GetStageKilogramsPerUnit(stage)
    if not abs(kpu - 1.0) <= 1e-9:
        problems.append(f"kilogramsPerUnit is {kpu}, wgps scenes are authored in kilograms (1.0)")
    if UsdGeom.GetStageUpAxis(stage) != UsdGeom.Tokens.z:
        problems.append("upAxis must be Z")
    transform_problems, evaluable = _transform_problems(stage)
    problems += transform_problems
    if not evaluable:
        return problems
    cams = _cameras(stage)
    if not cams:
        problems.append("no camera (UsdGeom.Camera)")
    elif len(cams) > 1:
        problems.append(
            f"{len(cams)} cameras ({', '.join(str(c.GetPath()) for c in cams)}): a task stage has exactly one"
        )
    for cam in cams:
        problems += _camera_problems(cam)
    for light in _lights(stage):
        problems += _light_problems(light)
    table = _find_role(stage, "table")
    if table is None:
        problems.append('no table (a prim with wgps:role = "table")')
    else:
        if not table.HasAPI(UsdPhysics.CollisionAPI):
            problems.append(f"table {table.GetPath()} has no collider (UsdPhysics.CollisionAPI)")
        try:
            if table.HasAPI(UsdPhysics.CollisionAPI):
                with np.errstate(all="ignore"):
                    _collider_mesh(table)
        except SceneError as exc:
            problems.append(f"table: {exc}")
        lo, hi = _table_range(table)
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
    object_problems, _, _ = _object_problems(stage, f"object {OBJECT_PRIM}")
    problems += object_problems
    problems += _physics_problems(stage.Traverse())
    return list(dict.fromkeys(problems))
