#!/usr/bin/env python
"""Generate the procedural parts in ``scenes/parts/`` (a development set, a test set and two of primitives).

    python tools/make_parts.py [--set dev|test|primitives|vision] [--count N] [--seed S] [--out scenes/parts]

Writes ``OUT/<set>/<set>_<family>_<k>.stl`` and ``.usda`` for k < N of every family of the set
(dev and test: nut, washer, flange, bolt, gear, bracket, blob, N = 2; primitives: cylinder, box,
sphere of varied size, N = 4; vision: the same families, N = 16) and ``OUT/<set>/manifest.json`` (name, family,
variant, size [m], mass [kg], density [kg/m^3], volume, seed, parameters). Without ``--set`` every
set is written, each from its own seed (dev 1, test 2, primitives 3, vision 4); ``--seed`` needs ``--set``.
The families, their parameter ranges and how the mass is kept in 20-300 g are described in
:mod:`wgps.scene.parts`. The output is deterministic: re-running leaves the files byte-identical.
Select a set by name elsewhere: ``python -m wgps.demo --objects parts-test``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:  # run as a script from a checkout without installing the package
    sys.path.insert(0, str(REPO_ROOT))

from wgps.scene.parts import PARTS_DIR, SET_COUNTS, SET_SEEDS, PartError, make_set, write_set  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--set", choices=sorted(SET_SEEDS), help="write only this set (default: all)")
    parser.add_argument("--count", type=int, help="parts per family (default: 2 per part family, 4 per primitive)")
    parser.add_argument("--seed", type=int, help="seed of the set (default: dev 1, test 2); needs --set")
    parser.add_argument("--out", type=Path, default=PARTS_DIR, help=f"parent folder of the sets (default {PARTS_DIR})")
    args = parser.parse_args(argv)
    if args.seed is not None and args.set is None:
        parser.error("--seed needs --set (the two sets must come from different seeds)")
    if args.count is not None and not 1 <= args.count <= 999:
        parser.error(f"--count must be 1-999, got {args.count}")
    sets = [args.set] if args.set else sorted(SET_SEEDS)
    try:
        for name in sets:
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
    except PartError as err:
        print(f"make_parts: error: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
