"""What the loader and the checks read off a task stage's prims: the prim paths, world transforms and
roles, the camera and light prims, the table's bounds, and an object's collision geometry and mass
(:func:`object_geometry`); :class:`SceneError`, the error of a stage that cannot be used.

:mod:`wgps.scene.validate` checks a stage with these, :mod:`wgps.scene.stage` loads it.
"""

from __future__ import annotations

import math

import numpy as np
import trimesh
from pxr import Usd, UsdGeom, UsdLux, UsdPhysics

from wgps.errors import WgpsError
from wgps.scene import objects

OBJECT_PRIM = "/World/Object"
ROBOT_PRIM = "/World/Robot"


class SceneError(WgpsError):
    """The USD stage is missing, unreadable or incomplete."""


def world_matrix(prim) -> np.ndarray:
    m = UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default())
    return np.array(m, dtype=np.float64).T  # USD stores row vectors: transpose to column convention


def _relative(prim, ancestor) -> np.ndarray:
    return np.linalg.inv(world_matrix(ancestor)) @ world_matrix(prim)


def find_role(stage, role: str):
    for prim in stage.Traverse():
        attr = prim.GetAttribute("wgps:role")
        if attr and attr.Get() == role:
            return prim
    return None


def stage_cameras(stage) -> list:
    return [prim for prim in stage.Traverse() if prim.IsA(UsdGeom.Camera)]


def stage_lights(stage) -> list:
    return [prim for prim in stage.Traverse() if prim.IsA(UsdLux.DistantLight)]


def table_range(table) -> tuple[np.ndarray, np.ndarray]:
    """The table's world bounds (min, max) [m]; NaN when empty."""
    box = UsdGeom.Imageable(table).ComputeWorldBound(0, UsdGeom.Tokens.default_).ComputeAlignedRange()
    if box.IsEmpty():
        return np.full(3, np.nan), np.full(3, np.nan)
    return np.array(box.GetMin(), dtype=np.float64), np.array(box.GetMax(), dtype=np.float64)


def as_number(value) -> float | None:
    """``value`` as a float, or None when it is not a plain number."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    return float(value)


def positive_attr(prim, name: str, unit: str) -> tuple[float | None, str | None]:
    """An attribute that must be a finite number > 0: (value, None) or (None, problem)."""
    attr = prim.GetAttribute(name)
    value = as_number(attr.Get()) if attr else None
    if value is None or not math.isfinite(value) or value <= 0:
        shown = objects.shorten(str(attr.Get() if attr else None), 80)
        return None, f"{prim.GetPath()}.{name} = {shown}: must be a finite number > 0 [{unit}]"
    return value, None


def collider_mesh(prim) -> trimesh.Trimesh | None:
    """The collision geometry of one collider prim in its own frame (None: a type wgps does not read)."""
    if prim.IsA(UsdGeom.Cube):
        s, problem = positive_attr(prim, "size", "m")
        if problem:
            raise SceneError(problem)
        return trimesh.creation.box(extents=(s, s, s))
    if prim.IsA(UsdGeom.Sphere):
        r, problem = positive_attr(prim, "radius", "m")
        if problem:
            raise SceneError(problem)
        return trimesh.creation.icosphere(subdivisions=3, radius=r)
    if prim.IsA(UsdGeom.Cylinder):
        r, problem = positive_attr(prim, "radius", "m")
        h, problem2 = positive_attr(prim, "height", "m")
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
    root = stage.GetPrimAtPath(root_path)
    if not root or not root.IsValid():
        raise SceneError(f"the stage has no object prim at {root_path}")
    root_pose = world_matrix(root)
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
            m = collider_mesh(prim)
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
    mass = float(value) if as_number(value) is not None else 0.0
    return mesh, mass
