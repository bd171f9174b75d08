"""World demo: scripted grasps of every object, with images, a table and a USD recording.

    python -m wgps.demo [--config configs/world.toml] [--objects cylinder,duck,parts-dev,path/to/part.stl]
                        [--out runs/demo] [--no-record] [--section.key value ...]

``--objects`` takes catalogue names, mesh/USD paths and generated part sets ("parts-dev", "parts-test":
every part of ``scenes/parts/<set>``, see ``tools/make_parts.py``). For each object: the arm is placed
at the planned grasping posture by IK in several batched worlds (the config's conditions), the gripper
closes and the arm returns to its initial configuration; the success, slip and lift are tabulated.
An object that cannot be grasped (too flat, too large for the gripper, out of reach, a failed
simulation: any error of its own world) gets a row with the reason and the demo goes on; names that
do not exist and unreadable or implausible mesh files end the run before any world is built.
Writes to ``--out``: ``grasps.md`` and ``grasps.csv`` (a generated part's family, size and mass from
its set's manifest), ``view_<object>.png`` (the camera's 150 x 150 view) and ``grasp_<object>.usda``
(a recording of the grasp to open in a USD viewer); ``<object>`` is a path's file stem, other
characters than letters, digits, ``-`` and ``_`` replaced by ``_``. Exit status 0 when every object
was held in every trial, else 1.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from pathlib import Path

from wgps.config import WorldConfig, load_config, resolve_path, split_cli_overrides
from wgps.errors import WgpsError, cli_main
from wgps.files import writable_folder

COLUMNS = [
    "object",
    "family",
    "size_mm",
    "mass_g",
    "trials",
    "success",
    "slip_mm_mean",
    "slip_mm_max",
    "lift_mm_min",
    "seconds",
    "note",
]


def unique_name(name: str, used: set[str]) -> str:
    """``name``, or ``name_2``, ``name_3``... if taken in ``used``; the result is added to ``used``."""
    unique, k = name, 1
    while unique in used:
        k += 1
        unique = f"{name}_{k}"
    used.add(unique)
    return unique


def output_stem(spec: str, used: set[str]) -> str:
    """The file-name part for ``spec``: a path's stem, sanitised as recording names are; unique in ``used``."""
    from wgps.recording import recording_path

    return unique_name(recording_path(Path("."), spec).stem, used)


def object_row(spec: str) -> dict:
    """The table row of ``spec`` before its grasp: its label and, for a generated part, family, size and mass."""
    from wgps.scene.objects import catalogue
    from wgps.scene.parts import part_info

    if spec in catalogue():
        label, info = spec, None
    else:
        label, info = Path(spec).stem, part_info(resolve_path(spec))
    row = dict.fromkeys(COLUMNS, "")
    row.update({"object": label, "trials": 0, "success": 0})
    if info:
        row["family"] = info.get("family", "")
        size = info.get("size") or []
        row["size_mm"] = " x ".join(f"{1000 * float(e):.0f}" for e in size)
        row["mass_g"] = f"{1000 * float(info.get('mass', math.nan)):.0f}"
    return row


def markdown(rows: list[dict]) -> str:
    def num(v, fmt: str) -> str:
        return "" if v == "" else format(v, fmt)

    lines = [
        "| object | family | size [mm] | mass [g] | success | slip mean [mm] | slip max [mm] | min lift [mm] "
        "| grasp time [s] | note |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        success = f"{r['success']}/{r['trials']}" if r["trials"] else "-"
        note = str(r["note"]).replace("|", "\\|")
        lines.append(
            f"| {r['object']} | {r['family']} | {r['size_mm']} | {r['mass_g']} | {success} "
            f"| {num(r['slip_mm_mean'], '.1f')} | {num(r['slip_mm_max'], '.1f')} | {num(r['lift_mm_min'], '.0f')} "
            f"| {num(r['seconds'], '.1f')} | {note} |"
        )
    return "\n".join(lines)


@cli_main
def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    argv, overrides = split_cli_overrides(argv)
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default="configs/world.toml")
    parser.add_argument("--objects", default="cylinder,cube,sphere,duck,nut,mechanical_part")
    parser.add_argument("--out", type=Path, default=Path("runs/demo"))
    parser.add_argument("--no-record", action="store_true", help="skip the USD recordings")
    args = parser.parse_args(argv)

    from wgps.scene.parts import check_objects, split_objects

    base = load_config(WorldConfig, args.config, overrides)
    objects = split_objects(args.objects)
    if not objects:
        parser.error("--objects is empty")
    check_objects(objects, base.scene)

    import warp as wp
    from PIL import Image
    from tqdm import tqdm

    from wgps.grasp.planner import GraspError
    from wgps.grasp.scripted import scripted_grasp
    from wgps.recording import Recorder
    from wgps.world import World

    wp.config.quiet = True
    writable_folder(args.out, "--out")
    rows, used = [], set()
    for spec in tqdm(objects, desc="objects", unit="object"):
        row = object_row(spec)
        stem = output_stem(spec, used)
        try:
            cfg = load_config(WorldConfig, args.config, overrides + [f"scene.object={spec}"])
            world = World(cfg, num_worlds=len(base.scene.conditions))
            Image.fromarray(world.render()[0]).save(args.out / f"view_{stem}.png")
            if not args.no_record:
                world.recorder = Recorder(world, args.out / f"grasp_{stem}.usda")
            t0 = time.perf_counter()
            try:
                out = scripted_grasp(world)
            finally:
                if world.recorder is not None:
                    world.recorder.close()
                    world.recorder = None
            row.update(
                {
                    "trials": len(out.success),
                    "success": int(out.success.sum()),
                    "slip_mm_mean": float(1000 * out.slip.mean()),
                    "slip_mm_max": float(1000 * out.slip.max()),
                    "lift_mm_min": float(1000 * out.lift.min()),
                    "seconds": time.perf_counter() - t0,
                }
            )
        except GraspError as exc:
            row["note"] = f"cannot grasp: {exc}"
        except WgpsError as exc:
            row["note"] = f"cannot run: {exc}"
        rows.append(row)
    with open(args.out / "grasps.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    table = markdown(rows)
    (args.out / "grasps.md").write_text(table + "\n")
    print(table)
    print(f"\nwrote {args.out}/grasps.md, grasps.csv, view_*.png" + ("" if args.no_record else ", grasp_*.usda"))
    return 0 if all(r["trials"] and r["success"] == r["trials"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
