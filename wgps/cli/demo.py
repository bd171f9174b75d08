"""Scripted grasps of every object: a table, images and USD recordings (no training).

    wgps demo [--config configs/world.toml] [--objects cylinder,duck,parts-dev,path/to/part.stl]
              [--out runs/demo] [--no-record] [--section.key VALUE ...]

``--objects`` takes catalogue names, mesh/USD paths and generated part sets ("parts-dev", "parts-test":
every part of ``scenes/parts/<set>``, see ``wgps parts``). For each object: the arm is placed at the
planned grasping posture by IK in several batched worlds (the config's conditions), the gripper
closes and the arm returns to its initial configuration; the success, slip and lift are tabulated.
An object that cannot be grasped (too flat, too large for the gripper, out of reach, a failed
simulation: any error of its own world) gets a row with the reason and the demo goes on; names that
do not exist and unreadable or implausible mesh files end the run before any world is built.
Writes to ``--out``: ``grasps.md`` and ``grasps.csv`` (a generated part's family, size and mass from
its set's manifest), ``view_<object>.png`` (the camera's 150 x 150 view) and ``grasp_<object>.usdc``
(a recording of the grasp to open in a USD viewer); ``<object>`` is a path's file stem, other
characters than letters, digits, ``-`` and ``_`` replaced by ``_``. Exit status 0 when every object
was held in every trial, else 1.
"""

from __future__ import annotations

import csv
import time
from pathlib import Path

from PIL import Image
from tqdm import tqdm

from wgps.config import WorldConfig, load_config
from wgps.errors import WgpsError
from wgps.evaluate.options import object_label, output_stem
from wgps.files import atomic_output, atomic_write, writable_folder
from wgps.scene.parts import check_objects, split_objects

SHARED = {"config": "configs/world.toml", "out": Path("runs/demo")}
OVERRIDES = True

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


def add_arguments(p) -> None:
    p.add_argument("--objects", default="cylinder,cube,sphere,duck,nut,mechanical_part")
    p.add_argument("--no-record", action="store_true", help="skip the USD recordings")


def run(args) -> int:
    base = load_config(WorldConfig, args.config, args.overrides)
    objects = split_objects(args.objects)
    if not objects:
        raise WgpsError("--objects is empty")
    check_objects(objects, base.scene)

    # deferred: the simulator (Warp, Newton) loads after the objects are checked, not for --help
    from wgps.grasp.planner import GraspError
    from wgps.grasp.scripted import scripted_grasp
    from wgps.recording import Recorder
    from wgps.scene.feasibility import check_task
    from wgps.world import World

    writable_folder(args.out, "--out")
    rows, used = [], set()
    for spec in tqdm(objects, desc="objects", unit="object"):
        row = dict.fromkeys(COLUMNS, "") | object_label(spec) | {"trials": 0, "success": 0}
        stem = output_stem(spec, used)
        try:
            cfg = load_config(WorldConfig, args.config, [*args.overrides, f"scene.object={spec}"])
            check_task(cfg, what=spec)  # a row that says why, before its World is built
            world = World(cfg, num_worlds=len(base.scene.conditions))
            with atomic_output(args.out / f"view_{stem}.png") as tmp:
                Image.fromarray(world.render()[0]).save(tmp)
            if not args.no_record:
                world.recorder = Recorder(world, args.out / f"grasp_{stem}.usdc")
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
    with atomic_output(args.out / "grasps.csv") as tmp, open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    table = markdown(rows)
    atomic_write(args.out / "grasps.md", table + "\n")
    print(table)
    print(f"\nwrote {args.out}/grasps.md, grasps.csv, view_*.png" + ("" if args.no_record else ", grasp_*.usdc"))
    return 0 if all(r["trials"] and r["success"] == r["trials"] for r in rows) else 1
