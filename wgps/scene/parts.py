"""The catalogue of generated part sets: which sets there are in ``scenes/parts/``, their manifests and
USD files, and part-set names wherever objects are listed.

``wgps parts`` writes the sets into ``scenes/parts/`` (``dev/``, ``test/``, ``primitives/`` and
``vision/``, each with a ``manifest.json``) with the generator, :mod:`wgps.scene.parts_gen`, which
describes the families, their ranges and the mass rule; :func:`part_set` lists a set's USD files by
name ("parts-dev", "parts-test"), and :func:`expand_objects` puts a set's parts wherever objects are
listed: ``wgps demo --objects parts-test`` and ``wgps evaluate --objects parts-test`` run every part of
it, ``algorithm.objects = ["parts-dev"]`` trains on every part of it. Training and evaluation read this
module at run time; it does not import the generator (manifold3d, trimesh).

The ``dev`` and ``test`` sets (seeds 1 and 2; 7 per family in dev, enough to rank changes, 2 in test)
hold user-like parts: nuts, washers, flanges, bolts, gears, brackets and blobs. Every tuning run uses
``parts-dev``; ``parts-test`` is the sealed test split (:mod:`wgps.evaluate.splits`).
The ``primitives`` set (``parts-primitives``, seed 3, 4 per
family: cylinders, boxes and faceted balls) is what policies train on. The ``vision`` set
(``parts-vision``, seed 4, 16 per family) holds more primitives of the same kinds, ranges and colours,
for vision pre-training data sets that show more shapes and colours than the policies train on
(``vision.objects``). Measured once (results/vision_shapes): a net pre-trained with them placed unseen
parts' grasp centres nearer, and the all-primitives policy on it grasped worse, so no config uses them.
The ``shapes`` set (``parts-shapes``, seed 5, 10 per family) holds parts of the dev and test families, other
draws than either: vision pre-training images only, so the net learns where the planner grasps shapes
other than the primitives (results/vision_precision); no policy trains or is judged on them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from wgps.config import PROJECT_ROOT
from wgps.errors import WgpsError
from wgps.scene.objects import MESH_SUFFIXES, USD_SUFFIXES, ObjectError, catalogue, resolve_object

PARTS_DIR = PROJECT_ROOT / "scenes" / "parts"
SET_PREFIX = "parts-"
MANIFEST = "manifest.json"
FAMILIES = ("nut", "washer", "flange", "bolt", "gear", "bracket", "blob")
#: Primitive shapes of varied size and proportion, standing: what policies train on.
PRIMITIVE_FAMILIES = ("cylinder", "box", "sphere")
ALL_FAMILIES = FAMILIES + PRIMITIVE_FAMILIES
#: Default seeds of the checked-in sets.
SET_SEEDS = {"dev": 1, "test": 2, "primitives": 3, "vision": 4, "shapes": 5}
#: The families of each set, and its default count per family.
SET_FAMILIES = {
    "dev": FAMILIES,
    "test": FAMILIES,
    "primitives": PRIMITIVE_FAMILIES,
    "vision": PRIMITIVE_FAMILIES,
    "shapes": FAMILIES,
}
SET_COUNTS = {"dev": 7, "test": 2, "primitives": 4, "vision": 16, "shapes": 10}


class PartError(WgpsError):
    """A part set cannot be found or a part cannot be generated."""


@dataclass
class Part:
    """One generated part in its resting pose (frame at the bottom centre of its bounding box)."""

    name: str
    family: str
    variant: str
    seed: int
    mesh: object  # trimesh.Trimesh
    density: float
    """[kg/m^3]"""
    mass: float
    """[kg] = density x volume"""
    params: dict = field(default_factory=dict)
    """The drawn shape parameters [m] (and counts)."""
    colour: tuple[float, float, float] | None = None
    """Display colour (linear RGB); None: the family's."""

    @property
    def size(self) -> list[float]:
        """Bounding box [x, y, z] [m] in the resting pose."""
        return [round(float(e), 5) for e in self.mesh.extents]

    def manifest_entry(self) -> dict:
        return {
            "name": self.name,
            "family": self.family,
            "variant": self.variant,
            "size": self.size,
            "mass": self.mass,
            "density": self.density,
            "volume": round(float(self.mesh.volume), 10),
            "seed": self.seed,
            "triangles": len(self.mesh.faces),
            "params": self.params,
        } | ({"colour": list(self.colour)} if self.colour else {})


# -- part sets ---------------------------------------------------------------------------------


def part_sets() -> list[str]:
    """Names of the generated sets in scenes/parts ("parts-dev", "parts-test", ...)."""
    return sorted(SET_PREFIX + p.parent.name for p in PARTS_DIR.glob(f"*/{MANIFEST}"))


def read_manifest(folder: Path) -> dict:
    """The manifest of a generated set's folder."""
    path = Path(folder) / MANIFEST
    try:
        return json.loads(path.read_text())
    except OSError as exc:
        raise PartError(f"cannot read {path}: {exc.strerror or exc} (run wgps parts)") from None
    except json.JSONDecodeError as exc:
        raise PartError(f"{path} is not valid JSON ({exc}); regenerate it with wgps parts") from None


def part_set(name: str) -> list[Path]:
    """The USD files of the generated set ``name`` ("parts-dev", "parts-test", "parts-primitives"), in
    manifest order; ``<set>:<family>`` (e.g. "parts-primitives:cylinder") keeps one family's."""
    name, _, family = name.partition(":")
    if not name.startswith(SET_PREFIX) or not (PARTS_DIR / name[len(SET_PREFIX) :] / MANIFEST).is_file():
        known = ", ".join(part_sets()) or "none"
        raise PartError(f"unknown part set {name!r} (generated sets: {known}; make them with wgps parts)")
    folder = PARTS_DIR / name[len(SET_PREFIX) :]
    entries = read_manifest(folder)["parts"]
    if family:
        families = sorted({p["family"] for p in entries})
        entries = [p for p in entries if p["family"] == family]
        if not entries:
            raise PartError(f"part set {name} has no family {family!r} (its families: {', '.join(families)})")
    paths = [folder / f"{p['name']}.usda" for p in entries]
    missing = [p.name for p in paths if not p.is_file()]
    if missing:
        raise PartError(f"part set {name}: {', '.join(missing)} missing in {folder} (run wgps parts)")
    return paths


def is_part_set(name: str) -> bool:
    return name.startswith(SET_PREFIX) and "/" not in name and "." not in name


def is_object_path(name: str) -> bool:
    """Whether ``name`` reads as a mesh or USD file path: it has a path separator or a mesh/USD suffix."""
    return "/" in name or "\\" in name or Path(name).suffix.lower() in MESH_SUFFIXES + USD_SUFFIXES


def expand_objects(names: list[str]) -> list[str]:
    """``names`` with every part-set name replaced by the paths of its USD files; catalogue names and
    file paths (:func:`is_object_path`, anywhere, not checked here) kept as given. Any other name
    raises an :class:`~wgps.scene.objects.ObjectError` naming it and what is accepted."""
    out: list[str] = []
    for n in names:
        if is_part_set(n):
            out.extend(str(p) for p in part_set(n))
        elif n in catalogue() or is_object_path(n):
            out.append(n)
        else:
            suffixes = ", ".join(MESH_SUFFIXES + USD_SUFFIXES)
            raise ObjectError(
                f"unknown object {n!r}: expected a catalogue name ({', '.join(catalogue())}), a generated part set "
                f"({', '.join(part_sets()) or 'none; make them with wgps parts'}) "
                f"or a mesh/USD file path ({suffixes})"
            )
    return out


def split_objects(text: str) -> list[str]:
    """A comma-separated ``--objects`` value: its non-empty entries, part sets expanded (:func:`expand_objects`)."""
    return expand_objects([o.strip() for o in text.split(",") if o.strip()])


def check_objects(specs: list[str], scene) -> None:
    """Resolve every object of ``specs`` with ``scene``'s (a SceneConfig) scale and mass, so that a wrong
    name or an unusable mesh file fails with its one-line error before any work."""
    for spec in specs:
        resolve_object(spec, scene.object_scale, scene.object_mass)


def part_info(path: str | Path) -> dict | None:
    """The manifest entry of a generated part's USD or STL file (from the manifest beside it), or None."""
    p = Path(path)
    manifest = p.parent / MANIFEST
    if p.suffix.lower() not in (".usda", ".stl") or not manifest.is_file():
        return None
    try:
        parts = json.loads(manifest.read_text()).get("parts", [])
    except (OSError, json.JSONDecodeError, AttributeError):
        return None
    return next((e for e in parts if isinstance(e, dict) and e.get("name") == p.stem), None)
