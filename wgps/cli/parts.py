"""Generate the procedural part sets in scenes/parts/ (dev, test, primitives, vision, shapes).

    wgps parts [--set dev|test|primitives|vision|shapes] [--count N] [--seed S] [--out scenes/parts]

Writes ``OUT/<set>/<set>_<family>_<k>.stl`` and ``.usda`` for k < N of every family of the set
(dev: nut, washer, flange, bolt, gear, bracket, blob, N = 7; test: the same, N = 2; primitives: cylinder, box,
sphere of varied size, N = 4; vision: the same families, N = 16; shapes: the dev families, N = 10) and
``OUT/<set>/manifest.json`` (name, family, variant, size [m], mass [kg], density [kg/m^3], volume, seed,
parameters). Without ``--set`` every set is written, each from its own seed (dev 1, test 2, primitives 3,
vision 4, shapes 5); ``--seed`` needs ``--set``. The families, their parameter ranges and how the mass is
kept in 20-300 g are described in :mod:`wgps.scene.parts`. The output is deterministic: re-running leaves
the files byte-identical.
Select a set by name elsewhere: ``wgps demo --objects parts-test``.
"""

from __future__ import annotations

from wgps.errors import WgpsError
from wgps.files import writable_folder
from wgps.scene.parts import PARTS_DIR, SET_COUNTS, SET_SEEDS
from wgps.scene.parts_gen import make_set, write_set

SHARED = {"seed": None, "out": PARTS_DIR}
USES_WARP = False


def add_arguments(p) -> None:
    p.add_argument("--set", choices=sorted(SET_SEEDS), help="write only this set (default: all)")
    p.add_argument(
        "--count",
        type=int,
        help="parts per family (default: 7 in dev, 2 in test, 4 per primitive, 16 in vision, 10 in shapes)",
    )
    # --seed: the set's seed (default: its own, dev 1, test 2, ...); needs --set. --out: the sets' parent folder.


def run(args) -> int:
    if args.seed is not None and args.set is None:
        raise WgpsError("--seed needs --set (the sets must come from different seeds)")
    if args.count is not None and not 1 <= args.count <= 999:
        raise WgpsError(f"--count must be 1-999, got {args.count}")
    sets = [args.set] if args.set else sorted(SET_SEEDS)
    writable_folder(args.out, "--out")
    for name in sets:  # a PartError (a WgpsError) ends the command with its one line
        seed = SET_SEEDS[name] if args.seed is None else args.seed
        parts = make_set(name, seed, args.count or SET_COUNTS[name])
        manifest = write_set(args.out / name, name, seed, parts)
        kb = sum(p.stat().st_size for p in manifest.parent.iterdir() if p.is_file()) / 1024
        for p in parts:
            size = " x ".join(f"{1000 * e:.1f}" for e in p.size)
            print(
                f"wrote {p.name}: {p.variant}, {size} mm, {1000 * p.mass:.1f} g at {p.density:.0f} kg/m^3, "
                f"{len(p.mesh.faces)} triangles"
            )
        print(f"set {name} (seed {seed}): {len(parts)} parts, {kb:.0f} KB in {manifest.parent}")
    return 0
