"""The part generator: procedurally generated test parts, what users' parts look like, in families,
from a seed. ``wgps parts`` (:mod:`wgps.cli.parts`) writes the sets with it (:func:`make_set`,
:func:`write_set`) and ``wgps scenes`` puts objects at rest with :func:`rest`; the sets are read at run
time through the catalogue, :mod:`wgps.scene.parts`, which does not import this module.

Families (lengths in mm; every part is drawn from its own seed, see :func:`make_part`):

* ``nut``: hex prism with a bore; across flats 12-60, height 0.5-0.9 x across flats, bore
  0.45-0.6 x across flats.
* ``washer``: thin annulus; outer diameter 25-100, bore 0.3-0.55 x outer, thickness 5-8 (5 mm is
  the loader's minimum thickness, :data:`wgps.scene.objects.OBJECT_SIZE_RANGE`).
* ``flange``: disc + hub + bore, 0, 3, 4 or 6 bolt holes; disc diameter 30-100, disc thickness
  5-12, hub 0.35-0.6 x disc diameter and 0.8-2.5 x disc thickness tall, bore 0.4-0.7 x hub.
* ``bolt``: even indices a hex bolt (shank diameter 5-16, shank length 20-90, head 1.6 x shank
  across flats, 0.65 x shank tall), odd indices a plain pin (diameter 5-20, length 20-100); lying
  or standing as their stable pose gives.
* ``gear``: spur gear with trapezoidal teeth; 10-24 teeth, tip diameter 25-100, face width 6-25,
  tooth depth 2.25 modules, bore 0.15-0.3 x tip diameter.
* ``bracket``: L-shaped plate with a hole in each leg long enough; legs 25-90 and 15-60, width
  12-50, plate thickness 3-6.
* ``blob``: organic; even indices a perturbed icosphere (radial noise smoothed over the mesh's
  neighbours, 0.1-0.3 of the radius), semi-axes 10-45 x 0.5-1 x 0.4-1; odd indices a union of 2-4
  spheres of radius 8-25, each overlapping the previous one.

Primitives (the ``primitives`` and ``vision`` sets):

* ``cylinder`` (standing), ``box`` (upright, footprint sides drawn apart) and ``sphere`` (a
  faceted ball, an icosphere of 80 faces): 20-100 mm tall, 20-80 mm wide (diameter or each footprint side), each
  in a random colour away from red, a density in 200-8,000 kg/m^3 (foam to steel), the same
  20-300 g mass rule. Cylinders and boxes stay standing as drawn; a ball is set down on a face (its
  most probable resting pose, :func:`rest`), or it rolls away.

Sizes and masses. A part's parameters are drawn uniformly in its family's ranges; it is then put in
its most stable resting pose (:func:`rest`) and kept only if it is 10-100 mm across (the larger
horizontal side), 5-100 mm tall, every side >= 5 mm, and its volume V lets a material density in
1,000-8,000 kg/m^3 give a mass in 20-300 g, i.e. 2.5 cm^3 <= V <= 300 cm^3; otherwise the part is
drawn again from the same generator (so small nuts and thin pins are rarer than the nominal ranges
suggest: they are too light even in steel). The density is then drawn uniformly in
[max(1000, 0.02 / V), min(8000, 0.3 / V)], rounded to 1 kg/m^3, and the mass is density x V: no
mass is clipped, size and density are chosen so that the mass falls in range by construction.

Files: ``<name>.stl`` (binary, metres, resting pose) and ``<name>.usda`` in the object-file
convention of ``wgps scenes objects`` (written by :func:`write_object_usd`): upAxis Z, SI units,
defaultPrim ``/Object`` with RigidBodyAPI, MassAPI (the mass above) and ``wgps:*`` customData, the
frame at the bottom centre of the bounding box, one ``/Object/geom`` mesh with CollisionAPI and a
convex-hull approximation, a physics-purpose binding to ``/Object/PhysicsMaterial`` (friction 1,
restitution 0). Output is deterministic: the same seed gives byte-identical files.
"""

from __future__ import annotations

import colorsys
import json
import math
from pathlib import Path

import manifold3d
import numpy as np
import shapely.geometry
import trimesh

from wgps.files import atomic_write, export_layer
from wgps.scene.object_usd import define_mesh, new_object_stage
from wgps.scene.parts import (
    ALL_FAMILIES,
    FAMILIES,
    MANIFEST,
    PRIMITIVE_FAMILIES,
    SET_FAMILIES,
    Part,
    PartError,
    part_info,
)

#: Larger horizontal side [m] of a generated part in its resting pose.
ACROSS_RANGE = (0.010, 0.100)
#: Height [m] of a generated part in its resting pose.
HEIGHT_RANGE = (0.005, 0.100)
#: Smallest side of the bounding box [m] (the loader rejects thinner objects).
MIN_SIDE = 0.005
MASS_RANGE = (0.020, 0.300)
DENSITY_RANGE = (1000.0, 8000.0)
#: Primitives may be foam or plastic as well: a large light box is a part a user has too.
PRIMITIVE_DENSITY_RANGE = (200.0, 8000.0)
#: Height [m] and width [m] (diameter, or each footprint side) of a generated primitive.
PRIMITIVE_HEIGHT = (0.020, 0.100)
PRIMITIVE_WIDTH = (0.020, 0.080)

# Display colours (linear RGB), none of them red (the robot is red).
COLOURS = {
    "nut": (0.60, 0.62, 0.65),
    "washer": (0.75, 0.75, 0.70),
    "flange": (0.35, 0.45, 0.60),
    "bolt": (0.45, 0.47, 0.50),
    "gear": (0.85, 0.70, 0.25),
    "bracket": (0.20, 0.55, 0.35),
    "blob": (0.55, 0.35, 0.75),
}


def primitive_colour(rng: np.random.Generator) -> tuple[float, float, float]:
    """A random display colour (linear RGB) away from red (the robot is red): hue 30-330 degrees, so the
    policy cannot take a shape's colour for the shape."""
    hue = rng.uniform(30.0, 330.0) / 360.0
    return tuple(round(c, 3) for c in colorsys.hsv_to_rgb(hue, rng.uniform(0.4, 0.9), rng.uniform(0.5, 0.95)))


# -- geometry ----------------------------------------------------------------------------------


def _from_manifold(solid):
    out = solid.to_mesh()
    mesh = trimesh.Trimesh(
        np.asarray(out.vert_properties, dtype=np.float64)[:, :3], np.asarray(out.tri_verts, dtype=np.int64)
    )
    # Booleans can leave coincident vertices on seams: weld them so the shell is closed.
    mesh.merge_vertices()
    mesh.remove_unreferenced_vertices()
    return mesh


def _to_manifold(mesh):
    return manifold3d.Manifold(
        manifold3d.Mesh(
            vert_properties=np.asarray(mesh.vertices, dtype=np.float32),
            tri_verts=np.asarray(mesh.faces, dtype=np.uint32),
        )
    )


def _segments(radius: float, lo: int = 12, hi: int = 32) -> int:
    """Segments around a circle of ``radius`` [m]: one per 5 mm of circumference, ``lo``-``hi`` (small files)."""
    return int(np.clip(round(2 * math.pi * radius / 0.005), lo, hi))


def _cyl(height: float, radius: float, segments: int | None = None, z0: float = 0.0):
    n = segments or _segments(radius)
    return manifold3d.Manifold.cylinder(height, radius, -1.0, n).translate((0.0, 0.0, z0))


def _bore(height: float, radius: float, segments: int | None = None):
    """A cylinder reaching 1 mm beyond both faces of a part ``height`` tall (for a through hole)."""
    return _cyl(height + 0.002, radius, segments, -0.001)


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def nut(rng: np.random.Generator):
    af = _u(rng, 0.012, 0.060)
    h = af * _u(rng, 0.5, 0.9)
    bore = af * _u(rng, 0.45, 0.6)
    hexagon = _cyl(h, af / 2 / math.cos(math.pi / 6), 6)
    params = {"across_flats": af, "height": h, "bore": bore}
    return hexagon - _bore(h, bore / 2), "hex", params


def washer(rng: np.random.Generator):
    d = _u(rng, 0.025, 0.100)
    bore = d * _u(rng, 0.3, 0.55)
    t = _u(rng, 0.005, 0.008)
    params = {"diameter": d, "bore": bore, "thickness": t}
    return _cyl(t, d / 2) - _bore(t, bore / 2), "plain", params


def flange(rng: np.random.Generator):
    d = _u(rng, 0.030, 0.100)
    t = _u(rng, 0.005, 0.012)
    hub = d * _u(rng, 0.35, 0.6)
    hub_h = t * _u(rng, 0.8, 2.5)
    bore = hub * _u(rng, 0.4, 0.7)
    holes = int(rng.choice([0, 3, 4, 6]))
    total = t + hub_h
    solid = _cyl(t, d / 2) + _cyl(hub_h + 0.0005, hub / 2, z0=t - 0.0005)
    solid = solid - _bore(total, bore / 2)
    ring = (d - hub) / 2
    hole = min(0.4 * ring, 0.010)
    if holes and hole >= 0.003:
        pitch = (d / 2 + hub / 2) / 2
        for k in range(holes):
            a = 2 * math.pi * k / holes
            solid = solid - _bore(t, hole / 2, 8).translate((pitch * math.cos(a), pitch * math.sin(a), 0.0))
    else:
        holes, hole = 0, 0.0
    params = {"diameter": d, "thickness": t, "hub": hub, "hub_height": hub_h, "bore": bore}
    params |= {"bolt_holes": holes, "bolt_hole": hole}
    return solid, f"{holes} holes", params


def bolt(rng: np.random.Generator, index: int):
    if index % 2 == 0:
        d = _u(rng, 0.005, 0.016)
        length = _u(rng, 0.020, 0.090)
        af, head_h = 1.6 * d, 0.65 * d
        head = _cyl(head_h, af / 2 / math.cos(math.pi / 6), 6)
        shank = _cyl(length + 0.0005, d / 2, _segments(d / 2, lo=12, hi=16), z0=head_h - 0.0005)
        return head + shank, "hex bolt", {"diameter": d, "length": length, "head_across_flats": af}
    d = _u(rng, 0.005, 0.020)
    length = _u(rng, 0.020, 0.100)
    return _cyl(length, d / 2, _segments(d / 2, lo=12, hi=16)), "pin", {"diameter": d, "length": length}


def gear(rng: np.random.Generator):
    teeth = int(rng.integers(10, 25))
    d = _u(rng, 0.025, 0.100)
    t = _u(rng, 0.006, 0.025)
    bore = d * _u(rng, 0.15, 0.3)
    module = d / (teeth + 2)
    tip, root = d / 2, d / 2 - 2.25 * module
    pitch = 2 * math.pi / teeth
    outline = []
    for k in range(teeth):
        a = k * pitch
        for r, da in ((root, -0.27), (tip, -0.12), (tip, 0.12), (root, 0.27)):
            outline.append((r * math.cos(a + da * pitch), r * math.sin(a + da * pitch)))
    body = manifold3d.Manifold.extrude(manifold3d.CrossSection([np.asarray(outline)]), t)
    params = {"teeth": teeth, "diameter": d, "thickness": t, "bore": bore, "module": module}
    return body - _bore(t, bore / 2), f"{teeth} teeth", params


def bracket(rng: np.random.Generator):
    a = _u(rng, 0.025, 0.090)
    b = _u(rng, 0.015, 0.060)
    w = _u(rng, 0.012, 0.050)
    th = _u(rng, 0.003, 0.006)
    profile = np.array([(0, 0), (a, 0), (a, th), (th, th), (th, b), (0, b)])
    # The L profile in x-z, extruded along y (extrude goes along z: rotate the result).
    solid = manifold3d.Manifold.extrude(manifold3d.CrossSection([profile]), w).rotate((90.0, 0.0, 0.0))
    hole = min(0.4 * w, 0.008)
    holes = 0
    if a - th > 2.5 * hole:  # a vertical hole through the base leg
        solid = solid - _bore(th, hole / 2, 10).translate(((a + th) / 2, -w / 2, 0.0))
        holes += 1
    if b - th > 2.5 * hole:  # a horizontal hole through the upright leg
        solid = solid - _bore(th, hole / 2, 10).rotate((0.0, 90.0, 0.0)).translate((0.0, -w / 2, (b + th) / 2))
        holes += 1
    params = {"leg_a": a, "leg_b": b, "width": w, "thickness": th, "hole": hole if holes else 0.0}
    return solid, f"{holes} holes", params


def blob(rng: np.random.Generator, index: int):
    if index % 2 == 0:
        sphere = trimesh.creation.icosphere(subdivisions=2)
        noise = rng.normal(size=len(sphere.vertices))
        neighbours = sphere.vertex_neighbors
        for _ in range(3):  # smooth the noise over the mesh: bumps, not spikes
            noise = np.array([0.5 * noise[i] + 0.5 * noise[n].mean() for i, n in enumerate(neighbours)])
        noise /= max(np.abs(noise).max(), 1e-9)
        amplitude = _u(rng, 0.1, 0.3)
        axes = np.array([_u(rng, 0.010, 0.045), 0.0, 0.0])
        axes[1], axes[2] = axes[0] * _u(rng, 0.5, 1.0), axes[0] * _u(rng, 0.4, 1.0)
        # Star-shaped (a radius per direction, all > 0): never self-intersecting.
        vertices = sphere.vertices * (1.0 + amplitude * noise)[:, None] * axes
        mesh = trimesh.Trimesh(vertices, sphere.faces)
        params = {"semi_axes": axes.tolist(), "amplitude": amplitude}
        return _to_manifold(mesh), "icosphere", params
    count = int(rng.integers(2, 5))
    radii = [_u(rng, 0.008, 0.025) for _ in range(count)]
    centres = [np.zeros(3)]
    for k in range(1, count):  # each sphere overlaps the previous one: one connected solid
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        centres.append(centres[-1] + direction * 0.7 * max(radii[k], radii[k - 1]))
    spheres = [
        manifold3d.Manifold.sphere(r, _segments(r, lo=12, hi=16)).translate(tuple(c)) for r, c in zip(radii, centres)
    ]
    solid = manifold3d.Manifold.batch_boolean(spheres, manifold3d.OpType.Add)
    return solid, f"{count} spheres", {"radii": radii, "centres": [c.tolist() for c in centres]}


def cylinder(rng: np.random.Generator):
    d, h = _u(rng, *PRIMITIVE_WIDTH), _u(rng, *PRIMITIVE_HEIGHT)
    return _cyl(h, d / 2, _segments(d / 2, lo=16, hi=32)), "standing", {"diameter": d, "height": h}


def box(rng: np.random.Generator):
    a, b, h = _u(rng, *PRIMITIVE_WIDTH), _u(rng, *PRIMITIVE_WIDTH), _u(rng, *PRIMITIVE_HEIGHT)
    solid = manifold3d.Manifold.cube((max(a, b), min(a, b), h), True).translate((0.0, 0.0, h / 2))
    return solid, "upright", {"length": max(a, b), "width": min(a, b), "height": h}


def sphere(rng: np.random.Generator):
    d = _u(rng, *PRIMITIVE_WIDTH)
    # Subdivision 1 (80 faces, about 10 degrees to tip over an edge), set down on a face (make_part): a
    # ball that stays where it is put. At 320 faces every sphere rolled away at rest (up to 30 cm in 2.5 s).
    mesh = trimesh.creation.icosphere(subdivisions=1, radius=d / 2)
    return _to_manifold(mesh), "faceted ball", {"diameter": d}


def standing(mesh):
    """``mesh`` as drawn (primitives are drawn standing, axis-aligned), bottom centre at 0."""
    mesh = mesh.copy()
    lo, hi = mesh.bounds
    mesh.apply_translation([-(lo[0] + hi[0]) / 2.0, -(lo[1] + hi[1]) / 2.0, -lo[2]])
    return mesh


MIN_TIP_DEG = 10.0
#: A part whose convex hull (what the simulator collides) tips at this angle [deg] or less is drawn again:
#: one at 1.4 deg tumbled at rest.
MIN_HULL_TIP_DEG = 5.0
"""A resting pose must tip at least this far [deg] before its centre of mass passes a support edge: the
tilt the grasp table calls a tumble. Below it contact jitter at rest tips the part into another pose."""


def rest(mesh):
    """``mesh`` in a stable resting pose, longer footprint side along x, bottom centre at 0.

    The pose is the most probable of trimesh's stable poses (``compute_stable_poses``, no
    centre-of-mass perturbation: deterministic) that tips at least :data:`MIN_TIP_DEG` (see
    :func:`tipping_angle`), else the one that tips furthest; the yaw the one that makes the footprint's
    minimum-area rectangle axis-aligned, as ``wgps scenes objects`` does for the SO-100 part.
    """
    transforms, _probabilities = trimesh.poses.compute_stable_poses(mesh, sigma=0.0, n_samples=1)
    angles = [tipping_angle(mesh.copy().apply_transform(t)) for t in transforms]
    steady = [k for k, a in enumerate(angles) if a >= MIN_TIP_DEG]
    mesh = mesh.copy()
    mesh.apply_transform(transforms[steady[0] if steady else int(np.argmax(angles))])
    to_rect, rect = trimesh.bounds.oriented_bounds_2D(mesh.convex_hull.vertices[:, :2])
    yaw = np.eye(4)
    yaw[:2, :2] = to_rect[:2, :2]
    if rect[1] > rect[0]:
        yaw = trimesh.transformations.rotation_matrix(np.pi / 2.0, [0, 0, 1]) @ yaw
    mesh.apply_transform(yaw)
    lo, hi = mesh.bounds
    mesh.apply_translation([-(lo[0] + hi[0]) / 2.0, -(lo[1] + hi[1]) / 2.0, -lo[2]])
    return mesh


def support_margin(mesh, tol: float = 1e-5) -> float:
    """Distance [m] of the centre of mass's projection inside the support polygon (the convex hull of
    the vertices within ``tol`` of the lowest point); negative when it falls outside."""
    z0 = mesh.vertices[:, 2].min()
    foot = mesh.vertices[mesh.vertices[:, 2] <= z0 + tol][:, :2]
    polygon = shapely.geometry.MultiPoint([tuple(p) for p in foot]).convex_hull
    com = shapely.geometry.Point(*mesh.center_mass[:2])
    if polygon.geom_type != "Polygon":
        return -float(polygon.distance(com)) if polygon.distance(com) > 0 else 0.0
    distance = float(polygon.exterior.distance(com))
    return distance if polygon.contains(com) else -distance


def tipping_angle(mesh, tol: float = 1e-5) -> float:
    """How far [deg] ``mesh``, as it lies, must tip about its nearest support edge before its centre of
    mass passes over it: atan(support margin / centre-of-mass height); negative when it already has."""
    margin = support_margin(mesh, tol)
    return math.degrees(math.atan2(margin, float(mesh.center_mass[2] - mesh.vertices[:, 2].min())))


def _density_range(family: str) -> tuple[float, float]:
    return PRIMITIVE_DENSITY_RANGE if family in PRIMITIVE_FAMILIES else DENSITY_RANGE


def _fits(mesh, family: str) -> bool:
    ext = mesh.extents
    v = mesh.volume
    density = _density_range(family)
    return (
        ACROSS_RANGE[0] <= max(ext[0], ext[1]) <= ACROSS_RANGE[1]
        and HEIGHT_RANGE[0] <= ext[2] <= HEIGHT_RANGE[1]
        and ext.min() >= MIN_SIDE
        and MASS_RANGE[0] / density[1] <= v <= MASS_RANGE[1] / density[0]
    )


def _rounded(params: dict) -> dict:
    def r(v):
        if isinstance(v, float):
            return round(v, 5)
        if isinstance(v, list):
            return [r(x) for x in v]
        return v

    return {k: r(v) for k, v in params.items()}


def part_seed(set_seed: int, family: str, index: int) -> int:
    """The seed of one part: it alone reproduces the part (``make_part(family, seed, index)``)."""
    return 10_000 * set_seed + 1000 * ALL_FAMILIES.index(family) + index


def make_part(family: str, seed: int, index: int, name: str = "", tries: int = 1000) -> Part:
    """Draw one part of ``family`` from ``seed`` (see the module docstring for the ranges and the mass rule)."""
    makers = {"nut": nut, "washer": washer, "flange": flange, "gear": gear, "bracket": bracket}
    makers |= {"cylinder": cylinder, "box": box, "sphere": sphere}  # bolt and blob also take the index
    rng = np.random.default_rng(seed)
    for _ in range(tries):
        if family in makers:
            solid, variant, params = makers[family](rng)
        elif family == "bolt":
            solid, variant, params = bolt(rng, index)
        elif family == "blob":
            solid, variant, params = blob(rng, index)
        else:
            raise PartError(f"unknown part family {family!r} (one of {', '.join(ALL_FAMILIES)})")
        mesh = _from_manifold(solid)
        if not mesh.is_watertight or not mesh.is_volume:
            continue
        primitive = family in PRIMITIVE_FAMILIES
        mesh = standing(mesh) if primitive and family != "sphere" else rest(mesh)
        if not _fits(mesh, family):
            continue
        if tipping_angle(mesh.convex_hull) <= MIN_HULL_TIP_DEG:  # the hull the simulator uses would tumble
            continue
        v = float(mesh.volume)
        # Density range that keeps the mass inside MASS_RANGE (a hair inside, for the rounding).
        density_range = _density_range(family)
        lo = max(density_range[0], 1.001 * MASS_RANGE[0] / v)
        hi = min(density_range[1], 0.999 * MASS_RANGE[1] / v)
        if lo > hi:
            continue
        density = float(round(rng.uniform(lo, hi)))
        mass = round(density * v, 5)
        colour = primitive_colour(rng) if primitive else None
        return Part(name or f"{family}_{index}", family, variant, seed, mesh, density, mass, _rounded(params), colour)
    raise PartError(f"no {family} from seed {seed} fits the size and mass ranges in {tries} draws")


def make_set(set_name: str, seed: int, count: int) -> list[Part]:
    """``count`` parts of every family of the set ``set_name`` (:data:`SET_FAMILIES`; names ``<set>_<family>_<k>``)."""
    return [
        make_part(family, part_seed(seed, family, k), k, f"{set_name}_{family}_{k}")
        for family in SET_FAMILIES.get(set_name, FAMILIES)
        for k in range(count)
    ]


# -- files -------------------------------------------------------------------------------------


def write_object_usd(path: Path, mesh, mass: float, description: str, colour, custom: dict | None = None) -> None:
    """Write ``mesh`` (trimesh, object frame) as a USD object file in the catalogue's convention, with
    ``custom`` as ``wgps:*`` customData."""
    stage, obj = new_object_stage(description, mass)
    for key, value in (custom or {}).items():
        obj.SetCustomDataByKey(f"wgps:{key}", value)
    define_mesh(stage, mesh, colour)
    path.parent.mkdir(parents=True, exist_ok=True)
    export_layer(stage.GetRootLayer(), path)


def write_part(folder: Path, part: Part) -> tuple[Path, Path]:
    """Write ``part`` as ``<name>.stl`` and ``<name>.usda`` into ``folder``; the two paths."""
    folder.mkdir(parents=True, exist_ok=True)
    stl, usd = folder / f"{part.name}.stl", folder / f"{part.name}.usda"
    atomic_write(stl, part.mesh.export(file_type="stl"))
    size = " x ".join(f"{1000 * e:.0f}" for e in part.size)
    description = (
        f"Generated {part.family} ({part.variant}), {size} mm, {1000 * part.mass:.0f} g "
        f"at {part.density:.0f} kg/m^3, {'standing' if part.family in PRIMITIVE_FAMILIES else 'resting pose'} "
        f"(tools/make_parts.py, seed {part.seed})."
    )
    custom = {"family": part.family, "variant": part.variant, "seed": part.seed}
    custom |= {"density": part.density, "mesh": stl.name, "generator": "tools/make_parts.py"}
    write_object_usd(usd, part.mesh, part.mass, description, part.colour or COLOURS[part.family], custom)
    return stl, usd


def write_set(folder: Path, set_name: str, seed: int, parts: list[Part]) -> Path:
    """Write every part of a set and its manifest into ``folder`` (stale part files are removed first)."""
    folder.mkdir(parents=True, exist_ok=True)
    for old in [*folder.glob("*.stl"), *folder.glob("*.usda")]:
        if part_info(old) is not None:
            old.unlink()
    for part in parts:
        write_part(folder, part)
    manifest = {
        "set": set_name,
        "seed": seed,
        "generator": "tools/make_parts.py",
        "units": {"size": "m", "mass": "kg", "density": "kg/m^3", "volume": "m^3"},
        "parts": [p.manifest_entry() for p in parts],
    }
    path = folder / MANIFEST
    atomic_write(path, json.dumps(manifest, indent=1) + "\n")
    return path
