"""Target objects: the catalogue in ``scenes/objects`` and any mesh file a user names."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from wgps.config import PROJECT_ROOT, resolve_path
from wgps.errors import WgpsError

OBJECTS_DIR = PROJECT_ROOT / "scenes" / "objects"
PRIMITIVES = ("cylinder", "cube", "sphere")
MESH_SUFFIXES = (".stl", ".obj", ".ply", ".off", ".glb", ".gltf")
USD_SUFFIXES = (".usd", ".usda", ".usdc")

# Anonymous USD layers made from user meshes must outlive the stages that reference them.
_LAYERS: dict[tuple, object] = {}


class ObjectError(WgpsError):
    """An object name or mesh file cannot be used."""


def catalogue() -> list[str]:
    """Names of the object files shipped in scenes/objects."""
    return sorted(p.stem for p in OBJECTS_DIR.glob("*.usda"))


def triangulate(counts: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """Fan-triangulate USD polygons (faceVertexCounts, faceVertexIndices) into [F, 3] triangles."""
    tris, start = [], 0
    for n in counts:
        for k in range(1, n - 1):
            tris.append((indices[start], indices[start + k], indices[start + k + 1]))
        start += n
    return np.asarray(tris, dtype=np.int64)


def resolve_object(spec: str, scale: float = 1.0, mass: float = 0.1) -> tuple[str, str]:
    """Name and USD layer identifier for an object given by catalogue name, USD file or mesh file."""
    if spec in catalogue():
        return spec, str(OBJECTS_DIR / f"{spec}.usda")
    path = resolve_path(spec)
    suffix = path.suffix.lower()
    if suffix not in USD_SUFFIXES + MESH_SUFFIXES:
        if not path.suffix:
            raise ObjectError(f"unknown object {spec!r}: expected one of {', '.join(catalogue())} or a mesh/USD file")
        raise ObjectError(f"object file {spec!r}: unsupported format {suffix} (use STL, OBJ, PLY or USD)")
    if not path.is_file():
        raise ObjectError(f"object file not found: {spec}")
    if suffix in USD_SUFFIXES:
        return path.stem, str(path.resolve())
    return path.stem, mesh_layer(path, scale, mass).identifier


def mesh_layer(path: Path, scale: float, mass: float):
    """An in-memory USD layer holding a mesh file as a rigid object, in the object-file convention.

    The convention (see tools/make_objects.py): defaultPrim /Object with RigidBodyAPI and MassAPI,
    frame at the bottom centre of the bounding box, a collider child with a convex-hull approximation.
    """
    import trimesh
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics, UsdShade, Vt

    key = (str(path.resolve()), scale, mass)
    if key in _LAYERS:
        return _LAYERS[key]
    try:
        mesh = trimesh.load(str(path), force="mesh")
    except Exception as exc:  # noqa: BLE001 -- trimesh raises many kinds; the user sees which
        raise ObjectError(f"cannot read mesh {path}: {exc}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ObjectError(f"mesh {path} has no triangles")
    mesh = mesh.copy()
    mesh.apply_scale(scale)
    lo, hi = mesh.bounds
    mesh.apply_translation([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, "/Object")
    stage.SetDefaultPrim(root.GetPrim())
    UsdPhysics.RigidBodyAPI.Apply(root.GetPrim())
    UsdPhysics.MassAPI.Apply(root.GetPrim()).CreateMassAttr(float(mass))
    geom = UsdGeom.Mesh.Define(stage, "/Object/geom")
    geom.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, p)) for p in mesh.vertices]))
    geom.CreateFaceVertexCountsAttr(Vt.IntArray([3] * len(mesh.faces)))
    geom.CreateFaceVertexIndicesAttr(Vt.IntArray(mesh.faces.reshape(-1).tolist()))
    geom.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    geom.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(0.85, 0.6, 0.2)]))
    UsdPhysics.CollisionAPI.Apply(geom.GetPrim())
    UsdPhysics.MeshCollisionAPI.Apply(geom.GetPrim()).CreateApproximationAttr(UsdPhysics.Tokens.convexHull)
    mat = UsdShade.Material.Define(stage, "/Object/PhysicsMaterial")
    api = UsdPhysics.MaterialAPI.Apply(mat.GetPrim())
    api.CreateStaticFrictionAttr(1.0)
    api.CreateDynamicFrictionAttr(1.0)
    UsdShade.MaterialBindingAPI.Apply(geom.GetPrim()).Bind(mat, UsdShade.Tokens.weakerThanDescendants, "physics")
    layer = Sdf.Layer.CreateAnonymous(f"{path.stem}.usda")
    layer.TransferContent(stage.GetRootLayer())
    _LAYERS[key] = layer
    return layer
