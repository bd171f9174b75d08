"""Target objects: the catalogue in ``scenes/objects`` and any mesh file a user names."""

from __future__ import annotations

import hashlib
import math
import os
import re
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


# -- plausibility rules, shared by user meshes, USD object files and the stage's own object --------

#: Range of an object's extents [m]: a gripper-sized object (outside it, the units are likely wrong).
OBJECT_SIZE_RANGE = (0.005, 0.5)
#: Range of an object's mass [kg].
OBJECT_MASS_RANGE = (0.005, 2.0)
#: Relative tolerance below which a mesh's spread along a principal direction counts as zero.
FLAT_TOLERANCE = 1e-6


def size_problem(points: np.ndarray, what: str, fix: str = "") -> str | None:
    """Why an object whose geometry has ``points`` [N, 3] (finite, spanning a volume) [m] is implausibly
    sized for a graspable object, or None: every side of its bounding box, and its thickness along its
    thinnest principal direction, must lie in :data:`OBJECT_SIZE_RANGE`."""
    pts = np.asarray(points, dtype=np.float64)
    lo, hi = OBJECT_SIZE_RANGE
    fix = fix or "check its units: wgps scenes are in metres"
    with np.errstate(all="ignore"):
        ext = np.ptp(pts, axis=0)
        size = " x ".join(f"{1000 * e:.4g}" for e in ext)
    if not (lo <= ext.min() and ext.max() <= hi):
        return f"{what} is {size} mm, each side must be {1000 * lo:g}-{1000 * hi:g} mm ({fix})"
    thickness = principal_widths(pts)[2]
    if thickness < lo:
        return (
            f"{what} is only {1000 * thickness:.3g} mm thick along its thinnest direction, "
            f"the minimum is {1000 * lo:g} mm ({fix})"
        )
    return None


def principal_widths(points: np.ndarray) -> np.ndarray:
    """[3] widths of ``points`` [N, 3] (finite) along their principal directions, largest first."""
    c = np.asarray(points, dtype=np.float64)
    with np.errstate(all="ignore"):
        c = c - c.mean(axis=0)
        norm = np.abs(c).max() if c.size else 0.0
        if norm == 0 or not np.isfinite(norm):
            return np.zeros(3) if norm == 0 else np.full(3, np.inf)
        _, _, vt = np.linalg.svd(c / norm, full_matrices=False)
        return np.sort(np.ptp(c @ vt.T, axis=0))[::-1]


def mass_problem(mass, what: str, fix: str = "") -> str | None:
    """Why ``mass`` [kg] is implausible for a graspable object, or None."""
    lo, hi = OBJECT_MASS_RANGE
    try:
        m = float(mass)
    except (TypeError, ValueError):
        return f"{what}: mass {mass!r} is not a number ({fix or 'set UsdPhysics.MassAPI physics:mass in kg'})"
    if math.isfinite(m) and lo <= m <= hi:
        return None
    return f"{what}: mass {m:g} kg is outside {lo:g}-{hi:g} kg ({fix or 'set UsdPhysics.MassAPI physics:mass in kg'})"


def mesh_problem(vertices: np.ndarray, faces: np.ndarray, what: str, flat: bool = True) -> str | None:
    """Why a triangle mesh cannot be an object's collision geometry, or None.

    Checked on the raw arrays, before trimesh or qhull sees them: vertices [N, 3] finite, at least
    one face, faces [F, 3] indexing existing vertices, and the vertices the faces use spanning a
    volume (not all coincident, collinear or coplanar; skipped when not ``flat``).
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        return f"{what}: vertices must be [N, 3], got shape {list(v.shape)}"
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        return (
            f"{what}: {int(bad.sum())} of {len(v)} vertices are not finite (NaN or inf; the first is vertex {first}); "
            "repair or re-export the mesh"
        )
    if f.size == 0:
        return f"{what} has no faces; a triangle mesh of a solid is needed"
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        return f"{what}: faces must be [F, 3] vertex indices, got shape {list(f.shape)} of {f.dtype}"
    out = (f < 0) | (f >= len(v))
    if out.any():
        face = int(np.flatnonzero(out.any(axis=1))[0])
        return (
            f"{what}: {int(out.any(axis=1).sum())} face(s) use vertex indices outside 0-{len(v) - 1} "
            f"(face {face} is {f[face].tolist()}); the file is corrupt, re-export it"
        )
    return flat_problem(v[np.unique(f)], what) if flat else None


def flat_problem(points: np.ndarray, what: str) -> str | None:
    """Why ``points`` [N, 3] (finite) do not span a volume, or None: the singular values of the centred
    points, computed with numpy before any convex hull (qhull fails on such input)."""
    p = np.unique(np.asarray(points, dtype=np.float64), axis=0)
    if len(p) < 4:
        return (
            f"{what} is degenerate: it has only {len(p)} distinct point{'s' if len(p) != 1 else ''}, "
            "a solid needs at least 4 not in one plane"
        )
    widths = principal_widths(p)
    if widths[1] <= FLAT_TOLERANCE * widths[0]:
        return f"{what} is degenerate: all its points lie on a line (no volume); a solid object is needed"
    if widths[2] <= FLAT_TOLERANCE * widths[0]:
        return f"{what} is degenerate: all its points lie in a plane (no volume); a solid object is needed"
    return None


def scale_problem(scale) -> str | None:
    """Why ``scene.object_scale`` cannot scale a mesh, or None."""
    try:
        s = float(scale)
    except (TypeError, ValueError):
        return f"scene.object_scale must be a number, got {scale!r}"
    if math.isfinite(s) and s > 0:
        return None
    return f"scene.object_scale must be a finite number > 0 (mesh units -> metres, e.g. 0.001 for mm), got {s:g}"


# -- USD files ---------------------------------------------------------------------------------


def usd_error_text(exc: BaseException, path: Path | str | None = None) -> str:
    """The readable part of a pxr error: ``FILE, line L, column C: what`` where pxr says where.

    pxr wraps the parser's message in ``Error in '<function>' at line N in file <source.cpp> : '...'``;
    the message itself starts with ``FILE:LINE:COL:`` for syntax errors, and for value errors (a tuple
    of the wrong size, say) names only the text that follows the error, which is looked up in ``path``.
    """
    text = str(exc)
    pieces = [
        p.strip().strip("'").strip()
        for p in re.split(r"Error in '[^']*' at line \d+ in file \S+ : '", text)
        if p.strip().strip("'").strip()
    ]
    message = pieces[0] if pieces else (text.strip() or type(exc).__name__)
    located = re.match(r"(?s)(.+?):(\d+):(\d+): (.*)", message)
    if located:
        where = f"{located.group(1)}, line {located.group(2)}, column {located.group(3)}"
        return f"{where}: {shorten(located.group(4))}"
    where = str(path) if path is not None else "USD"
    snippet = re.search(r"(?s) at '(.*)' in (<[^>]*>)\s*$", message)
    if snippet and path is not None:
        head = message[: snippet.start()].rstrip(". ")
        prim = snippet.group(2)
        try:
            source = Path(path).read_text(errors="replace")
        except OSError:
            source = ""
        key = snippet.group(1)[:80]
        pos = source.find(key) if key.strip() else -1
        if pos >= 0 and source.find(key, pos + 1) < 0:
            line = source.count("\n", 0, pos) + 1
            col = pos - (source.rfind("\n", 0, pos) + 1) + 1
            where = f"{path}, line {line}, column {col}"
        return f"{where}: {shorten(head)} in {prim}"
    return f"{where}: {shorten(message)}"


def shorten(text: str, limit: int = 200) -> str:
    """``text`` on one line, cut to ``limit`` characters."""
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def open_usd_layer(path: Path, error: type[WgpsError], what: str = "USD file"):
    """Open (parse) a USD layer; a parse error raises ``error`` naming the file, line and column."""
    from pxr import Sdf  # deferred: pxr loads to read a USD file; the catalogue stays light

    try:
        # A layer already open is re-read: the file may have changed since.
        ident = os.path.abspath(path)
        layer = Sdf.Layer.Find(ident)
        if layer is None:
            layer = Sdf.Layer.FindOrOpen(ident)
        else:
            layer.Reload(force=True)
    except Exception as exc:  # noqa: BLE001 -- pxr raises Tf.ErrorException with the parser's text
        raise error(f"cannot parse {what} {usd_error_text(exc, path)} (fix the USD text there)") from None
    if layer is None:
        raise error(f"cannot open {what} {path} (not a USD file?)")
    return layer


def object_file(spec: str) -> Path:
    """The file an object spec names: a catalogue name its ``scenes/objects`` file, else the path
    (:func:`~wgps.config.resolve_path`), which need not exist."""
    return OBJECTS_DIR / f"{spec}.usda" if spec in catalogue() else resolve_path(spec)


def resolve_object(spec: str, scale: float = 1.0, mass: float = 0.1) -> tuple[str, str]:
    """Name and USD layer identifier for an object given by catalogue name, USD file or mesh file."""
    path = object_file(spec)
    if spec in catalogue():
        return spec, str(path)
    suffix = path.suffix.lower()
    if suffix not in USD_SUFFIXES + MESH_SUFFIXES:
        if not path.suffix:
            raise ObjectError(f"unknown object {spec!r}: expected one of {', '.join(catalogue())} or a mesh/USD file")
        raise ObjectError(f"object file {spec!r}: unsupported format {suffix} (use STL, OBJ, PLY or USD)")
    if not path.is_file():
        raise ObjectError(f"object file not found: {spec}")
    if suffix in USD_SUFFIXES:
        # Parse it here, so a syntax error names this file (the stage's loader checks its geometry).
        open_usd_layer(path, ObjectError, "USD object file")
        return path.stem, str(path.resolve())
    return path.stem, mesh_layer(path, scale, mass).identifier


def read_mesh_file(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Raw vertices [N, 3] and triangles [F, 3] of a mesh file, before any processing."""
    import trimesh  # deferred: trimesh (1 s) loads to read a mesh; the catalogue stays light

    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:  # noqa: BLE001 -- trimesh raises many kinds; the user sees which
        where = _obj_bad_index(path) if path.suffix.lower() == ".obj" else None
        raise ObjectError(where or f"cannot read mesh {path}: {shorten(str(exc)) or type(exc).__name__}") from None
    if not isinstance(mesh, trimesh.Trimesh):
        raise ObjectError(f"mesh {path} has no triangles (it loads as a {type(mesh).__name__})")
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces)


def _obj_bad_index(path: Path) -> str | None:
    """Where an OBJ file's face refers to a vertex that does not exist (trimesh raises an IndexError)."""
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return None
    n = 0
    for number, line in enumerate(lines, 1):
        tokens = line.split()
        if not tokens:
            continue
        if tokens[0] == "v":
            n += 1
        elif tokens[0] == "f":
            for t in tokens[1:]:
                try:
                    i = int(t.split("/")[0])
                except ValueError:
                    continue
                if i == 0 or i > n or i < -n:
                    return (
                        f"mesh {path}, line {number}: face vertex {i} does not exist ({n} vertices defined so far, "
                        "OBJ indices start at 1); the file is corrupt, re-export it"
                    )
    return None


def check_mesh(vertices: np.ndarray, faces: np.ndarray, scale: float, what: str) -> np.ndarray:
    """The scaled vertices of a user mesh after every check (raises :class:`ObjectError`)."""
    problem = mesh_problem(vertices, faces, what, flat=False)
    if problem:
        raise ObjectError(problem)
    with np.errstate(over="ignore", invalid="ignore"):
        scaled = np.asarray(vertices, dtype=np.float64) * float(scale)
    used = scaled[np.unique(faces)]
    if not np.isfinite(used).all():
        raise ObjectError(
            f"{what}: scaling by scene.object_scale = {scale:g} overflows (vertices up to "
            f"{np.abs(vertices).max():.3g}); check the scale and the mesh's units"
        )
    fix = f"after scene.object_scale = {scale:g}: set it to the mesh's unit in metres, e.g. 0.001 for mm"
    # Too large first: one far-off vertex would otherwise make the rest look flat.
    too_large = np.ptp(used, axis=0).max() > OBJECT_SIZE_RANGE[1]
    problem = (size_problem(used, what, fix) if too_large else None) or flat_problem(used, what)
    problem = problem or size_problem(used, what, fix)
    if problem:
        raise ObjectError(problem)
    return scaled


def mesh_layer(path: Path, scale: float, mass: float):
    """An in-memory USD layer holding a mesh file as a rigid object, in the object-file convention.

    The convention (see ``wgps scenes objects``): defaultPrim /Object with RigidBodyAPI and MassAPI,
    frame at the bottom centre of the bounding box, a collider child with a convex-hull approximation.
    The mesh is checked (:func:`check_mesh`) before any geometry processing.
    """
    # deferred: trimesh (1 s) and pxr load to read a mesh; the catalogue stays light
    import trimesh
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics, UsdShade, Vt

    for problem in (scale_problem(scale), mass_problem(mass, f"mesh {path}", "set scene.object_mass in kg")):
        if problem:
            raise ObjectError(problem)
    try:
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError as exc:
        raise ObjectError(f"cannot read mesh {path}: {exc.strerror or exc}") from None
    key = (str(path.resolve()), digest, float(scale), float(mass))
    if key in _LAYERS:
        return _LAYERS[key]
    vertices, faces = read_mesh_file(path)
    scaled = check_mesh(vertices, faces, scale, f"mesh {path}")
    mesh = trimesh.Trimesh(scaled, faces, process=True)
    if len(mesh.faces) == 0:
        raise ObjectError(f"mesh {path} has no triangles left after merging duplicate vertices")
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
