"""How well the world holds parts, lever by lever: a rest check and scripted grasps per object.

    wgps grasp-table [--objects cube,cylinder,sphere,duck,nut,mechanical_part,parts-test]
                     [--placements 10] [--spread 0.05] [--levers mujoco,featherstone] [--seed 0]
                     [--config configs/world.toml] [--out runs/grasp_table] [--section.key VALUE ...]

``--objects`` takes what ``wgps demo`` takes (catalogue names, mesh/USD paths, generated part
sets). Each object gets P = ``--placements`` random placements (``random_conditions``: offsets up to
``--spread`` m in x and y, any yaw), drawn in turn from one generator seeded by ``--seed``; every lever
of an object sees the same placements. A lever is a named set of config overrides, applied on top of
the config and the command line's ``--section.key VALUE`` when building that lever's World of P worlds:
the built-in "mujoco" (``grasp.solver=mujoco``) and "featherstone" (``grasp.solver=featherstone``), or
``NAME:section.key=value[+section.key=value...]`` for any other.

Per object and lever it measures:

* the rest check: an episode of ``sim.horizon`` control steps with zero arm torque (the arm held by
  gravity compensation, fingers open); per world the object's horizontal drift [mm], its height change
  [mm], its tilt [deg] (how far its rotation since the start tips the vertical) and its turn [deg] (the
  whole rotation angle, yaw on the table included). A world is "launched" when the object rose more than
  10 mm or drifted more than 20 mm, "tumbled" when it tilted more than 10 deg (a spin in place is not). The
  check does not depend on the grasp section, so levers differing only there share one check.
* the scripted grasp (as :func:`wgps.grasp.scripted.scripted_grasp`: reset, IK to the planned grasping
  posture, grasp): held k/P, slip mean and max [mm] over all P trials, the smallest lift [mm], the
  outcome reasons counted, and the wall time [s] of ``World.grasp`` alone (close, return, judge; on
  MuJoCo it includes building the MuJoCo model).

An object that cannot be planned or built (a GraspError or WgpsError) gets rows with the reason and the
command goes on; a diverged rest check is reported in the flags and the grasp still runs. Unknown objects,
levers or config keys end the run before any world is built.

Writes to ``--out``: ``grasp_table.md`` (one table per lever, then a per-family summary per lever: parts,
trials, held, rate with its 95% Wilson interval, slip mean; catalogue objects count as the family
"catalogue") and ``grasp_table.csv`` (one row per object x lever), and prints the Markdown.
"""

from __future__ import annotations

import csv
import io
import time
from collections import Counter
from pathlib import Path

import numpy as np
from tqdm import tqdm

from wgps.config import ConfigError, WorldConfig, load_config, to_dict
from wgps.errors import SimulationError, WgpsError
from wgps.evaluate.options import object_label
from wgps.evaluate.reports import wilson
from wgps.files import atomic_write, writable_folder
from wgps.scene.parts import check_objects, split_objects
from wgps.transforms import matrix_from_quat

SHARED = {"config": "configs/world.toml", "seed": 0, "out": Path("runs/grasp_table")}
OVERRIDES = True

BUILTIN_LEVERS = {
    "mujoco": ["grasp.solver=mujoco"],
    "featherstone": ["grasp.solver=featherstone"],
}
LAUNCH_RISE_MM = 10.0
LAUNCH_DRIFT_MM = 20.0
TUMBLE_TILT_DEG = 10.0

COLUMNS = [
    "lever",
    "object",
    "family",
    "size_mm",
    "mass_g",
    "trials",
    "rest_drift_mm_mean",
    "rest_drift_mm_max",
    "rest_dz_mm_min",
    "rest_dz_mm_max",
    "rest_tilt_deg_mean",
    "rest_tilt_deg_max",
    "rest_turn_deg_max",
    "launched",
    "tumbled",
    "rest_note",
    "success",
    "slip_mm_mean",
    "slip_mm_max",
    "lift_mm_min",
    "grasp_s",
    "reasons",
]


def parse_levers(text: str) -> dict[str, list[str]]:
    """``--levers`` as {name: overrides}: built-in names, or ``NAME:key=value[+key=value...]``."""
    levers = {}
    for item in (s.strip() for s in text.split(",")):
        if not item:
            continue
        name, sep, body = item.partition(":")
        name = name.strip()
        if sep:
            overrides = [o.strip() for o in body.split("+") if o.strip()]
            if not name or not overrides:
                raise ConfigError(f"lever {item!r} must look like NAME:section.key=value[+section.key=value...]")
        elif name in BUILTIN_LEVERS:
            overrides = BUILTIN_LEVERS[name]
        else:
            raise ConfigError(
                f"unknown lever {name!r}: expected {', '.join(BUILTIN_LEVERS)} or NAME:section.key=value[+...]"
            )
        if name in levers:
            raise ConfigError(f"lever {name!r} is given twice")
        levers[name] = overrides
    if not levers:
        raise ConfigError("--levers is empty")
    return levers


def rest_check(world, conditions: np.ndarray) -> dict:
    """Run ``sim.horizon`` zero-torque steps from ``conditions: [P, 3]``; per-world drift, height change
    and tilt of the object (each [P]: mm, mm, deg) and the launched / tumbled counts."""
    world.reset(conditions)
    start = world.object_poses()
    zero_u = np.zeros((world.num_worlds, 7))
    for _ in range(world.cfg.sim.horizon):
        world.step(zero_u)
    end = world.object_poses()
    drift_mm = 1000 * np.linalg.norm(end[:, :2] - start[:, :2], axis=1)
    dz_mm = 1000 * (end[:, 2] - start[:, 2])
    # Tilt: how far the rotation since the start tips the vertical (a yaw on the table is not a tumble);
    # turn: the whole rotation angle, yaw included.
    rot = np.stack([matrix_from_quat(b) @ matrix_from_quat(a).T for a, b in zip(start[:, 3:], end[:, 3:])])
    tilt_deg = np.degrees(np.arccos(np.clip(rot[:, 2, 2], -1.0, 1.0)))
    turn_deg = np.degrees(np.arccos(np.clip((np.trace(rot, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)))
    launched = (dz_mm > LAUNCH_RISE_MM) | (drift_mm > LAUNCH_DRIFT_MM)
    return {
        "rest_drift_mm_mean": float(drift_mm.mean()),
        "rest_drift_mm_max": float(drift_mm.max()),
        "rest_dz_mm_min": float(dz_mm.min()),
        "rest_dz_mm_max": float(dz_mm.max()),
        "rest_tilt_deg_mean": float(tilt_deg.mean()),
        "rest_tilt_deg_max": float(tilt_deg.max()),
        "rest_turn_deg_max": float(turn_deg.max()),
        "launched": int(launched.sum()),
        "tumbled": int((tilt_deg > TUMBLE_TILT_DEG).sum()),
    }


def timed_grasp(world, conditions: np.ndarray):
    """The scripted grasp from ``conditions: [P, 3]``; (GraspOutcome, wall seconds of ``world.grasp``)."""
    # deferred: the simulator (Warp, Newton) loads only when the command runs, not for --help
    from wgps.ik import solve_tool_ik

    world.reset(conditions)
    world.set_arm(solve_tool_ik(world, np.stack([g.tool_pose for g in world.grasps])))
    t0 = time.perf_counter()
    out = world.grasp()
    return out, time.perf_counter() - t0


def grasp_columns(out, seconds: float) -> dict:
    """The table columns of a GraspOutcome (lengths [m] given in mm)."""
    return {
        "success": int(out.success.sum()),
        "slip_mm_mean": float(1000 * out.slip.mean()),
        "slip_mm_max": float(1000 * out.slip.max()),
        "lift_mm_min": float(1000 * out.lift.min()),
        "grasp_s": seconds,
        "reasons": ", ".join(f"{r} {k}" for r, k in Counter(out.reason.tolist()).most_common()),
    }


def measure(cfgs: dict[str, WorldConfig], conditions: np.ndarray, label: dict) -> list[dict]:
    """One row per lever (``cfgs``: its config, object included) starting from ``label``: the object's rest
    check (shared by levers whose configs differ only in the grasp section) and its scripted grasp from
    ``conditions: [P, 3]``."""
    # deferred: the simulator (Warp, Newton) loads only when the command runs, not for --help
    from wgps.grasp.planner import GraspError
    from wgps.world import World

    rows, rests = [], {}
    for lever, cfg in cfgs.items():
        row = dict.fromkeys(COLUMNS, "")
        row.update(label, lever=lever, trials=0, success=0)
        rows.append(row)
        try:
            world = World(cfg, num_worlds=len(conditions))
            rest_key = repr({k: v for k, v in to_dict(cfg).items() if k != "grasp"})
            if rest_key not in rests:
                try:
                    rests[rest_key] = rest_check(world, conditions)
                except SimulationError as exc:
                    rests[rest_key] = {"rest_note": f"rest failed: {exc}"}
            row.update(rests[rest_key])
            row.update(grasp_columns(*timed_grasp(world, conditions)), trials=len(conditions))
        except GraspError as exc:
            row["reasons"] = f"cannot grasp: {exc}"
        except WgpsError as exc:
            row["reasons"] = f"cannot run: {exc}"
    return rows


def _num(v, fmt: str) -> str:
    return "" if v == "" else format(v, fmt)


def _cell(v) -> str:
    return str(v).replace("|", "\\|")


def lever_table(rows: list[dict], placements: int) -> list[str]:
    lines = [
        "| object | family | size [mm] | mass [g] | rest drift max [mm] | rest tilt max [deg] | rest turn max [deg] "
        "| rest flags | success | slip mean [mm] | slip max [mm] | min lift [mm] | grasp [s] | reasons |",
        "|---" * 14 + "|",
    ]
    for r in rows:
        if r["rest_note"]:
            flags = r["rest_note"]
        elif r["launched"] == "":
            flags = ""
        else:
            flags = ", ".join(f"{k} {r[k]}/{placements}" for k in ("launched", "tumbled") if r[k]) or "ok"
        success = f"{r['success']}/{r['trials']}" if r["trials"] else "-"
        lines.append(
            f"| {r['object']} | {r['family']} | {r['size_mm']} | {r['mass_g']} "
            f"| {_num(r['rest_drift_mm_max'], '.1f')} | {_num(r['rest_tilt_deg_max'], '.1f')} "
            f"| {_num(r['rest_turn_deg_max'], '.1f')} | {_cell(flags)} "
            f"| {success} | {_num(r['slip_mm_mean'], '.1f')} | {_num(r['slip_mm_max'], '.1f')} "
            f"| {_num(r['lift_mm_min'], '.0f')} | {_num(r['grasp_s'], '.2f')} | {_cell(r['reasons'])} |"
        )
    return lines


def family_table(rows: list[dict], levers: list[str]) -> list[str]:
    """Per lever and family: parts, those that ran, trials, held, rate [95% Wilson interval], slip mean [mm]
    (over every trial of the parts that ran)."""

    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["lever"], r["family"] or "catalogue"), []).append(r)
    lines = [
        "| lever | family | parts | ran | trials | held | rate [95% CI] | slip mean [mm] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for (lever, family), group in sorted(groups.items(), key=lambda kv: (levers.index(kv[0][0]), kv[0][1])):
        ran = [r for r in group if r["trials"]]
        trials = sum(r["trials"] for r in ran)
        held = sum(r["success"] for r in ran)
        if trials:
            lo, hi = wilson(held, trials)
            rate = f"{held / trials:.2f} [{lo:.2f}, {hi:.2f}]"
            slip = f"{sum(r['slip_mm_mean'] * r['trials'] for r in ran) / trials:.1f}"
        else:
            rate, slip = "-", ""
        lines.append(f"| {lever} | {family} | {len(group)} | {len(ran)} | {trials} | {held} | {rate} | {slip} |")
    return lines


def markdown(rows: list[dict], levers: list[str], placements: int, spread: float) -> str:
    lines = [f"# Grasp table: {placements} placements per object, spread {1000 * spread:.0f} mm, any yaw"]
    for lever in levers:
        lines += ["", f"## {lever}", "", *lever_table([r for r in rows if r["lever"] == lever], placements)]
    lines += ["", "## Per family", "", *family_table(rows, levers)]
    return "\n".join(lines)


def csv_text(rows: list[dict]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def add_arguments(parser) -> None:
    parser.add_argument("--objects", default="cube,cylinder,sphere,duck,nut,mechanical_part,parts-test")
    parser.add_argument("--placements", type=int, default=10, help="P, random placements (worlds) per object")
    parser.add_argument("--spread", type=float, default=0.05, help="largest x and y offset of a placement [m]")
    parser.add_argument("--levers", default="mujoco,featherstone")
    # --seed: of the placements


def run(args) -> int:
    overrides = args.overrides
    if args.placements < 1:
        raise WgpsError(f"--placements must be >= 1, got {args.placements}")
    if not args.spread >= 0:
        raise WgpsError(f"--spread must be >= 0 [m], got {args.spread}")

    levers = parse_levers(args.levers)
    base = load_config(WorldConfig, args.config, overrides)
    objects = split_objects(args.objects)
    if not objects:
        raise WgpsError("--objects is empty")
    check_objects(objects, base.scene)
    for name, lever in levers.items():  # so does a bad lever override
        try:
            load_config(WorldConfig, args.config, overrides + lever)
        except ConfigError as exc:
            raise ConfigError(f"lever {name!r}: {exc}") from None

    # deferred: the simulator (Warp, Newton) loads only when the command runs, not for --help
    from wgps.world import random_conditions

    writable_folder(args.out, "--out")
    rng = np.random.default_rng(args.seed)
    rows = []
    for spec in tqdm(objects, desc="objects", unit="object"):
        conditions = random_conditions(args.placements, args.spread, rng)
        label = object_label(spec)
        cfgs = {
            name: load_config(WorldConfig, args.config, overrides + [f"scene.object={spec}", *lever])
            for name, lever in levers.items()
        }
        rows += measure(cfgs, conditions, label)
    table = markdown(rows, list(levers), args.placements, args.spread)
    atomic_write(args.out / "grasp_table.md", table + "\n")
    atomic_write(args.out / "grasp_table.csv", csv_text(rows))
    print(table)
    print(f"\nwrote {args.out}/grasp_table.md, grasp_table.csv")
    return 0
