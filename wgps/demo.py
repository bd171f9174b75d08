"""World demo: scripted grasps of every object, with images, a table and a USD recording.

    python -m wgps.demo [--config configs/world.toml] [--objects cylinder,duck] [--out runs/demo]
                        [--section.key value ...]

For each object: the arm is placed at the planned grasping posture by IK in several batched
worlds (the config's conditions), the gripper closes and the arm returns to its initial
configuration; the success, slip and lift are tabulated. Writes to ``--out``: ``grasps.md`` and
``grasps.csv``, ``view_<object>.png`` (the camera's 150 x 150 view) and ``grasp_<object>.usda``
(a recording of the grasp to open in a USD viewer).
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

from wgps.config import WorldConfig, load_config, split_cli_overrides
from wgps.errors import cli_main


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

    import warp as wp
    from PIL import Image
    from tqdm import tqdm

    from wgps.grasp.scripted import scripted_grasp
    from wgps.recording import Recorder
    from wgps.world import World

    wp.config.quiet = True
    base = load_config(WorldConfig, args.config, overrides)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in tqdm(args.objects.split(","), desc="objects", unit="object"):
        cfg = load_config(WorldConfig, args.config, overrides + [f"scene.object={name}"])
        world = World(cfg, num_worlds=len(base.scene.conditions))
        Image.fromarray(world.render()[0]).save(args.out / f"view_{name}.png")
        if not args.no_record:
            world.recorder = Recorder(world, args.out / f"grasp_{name}.usda")
        t0 = time.perf_counter()
        out = scripted_grasp(world)
        seconds = time.perf_counter() - t0
        if world.recorder is not None:
            world.recorder.close()
            world.recorder = None
        rows.append(
            {
                "object": name,
                "trials": len(out.success),
                "success": int(out.success.sum()),
                "slip_mm_mean": float(1000 * out.slip.mean()),
                "slip_mm_max": float(1000 * out.slip.max()),
                "lift_mm_min": float(1000 * out.lift.min()),
                "seconds": seconds,
            }
        )
    with open(args.out / "grasps.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    lines = [
        "| object | success | slip mean [mm] | slip max [mm] | min lift [mm] | grasp time [s] |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['object']} | {r['success']}/{r['trials']} | {r['slip_mm_mean']:.1f} | {r['slip_mm_max']:.1f} "
            f"| {r['lift_mm_min']:.0f} | {r['seconds']:.1f} |"
        )
    table = "\n".join(lines)
    (args.out / "grasps.md").write_text(table + "\n")
    print(table)
    print(f"\nwrote {args.out}/grasps.md, grasps.csv, view_*.png" + ("" if args.no_record else ", grasp_*.usda"))
    return 0 if all(r["success"] == r["trials"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
