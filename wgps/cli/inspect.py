"""Inspect a task stage: what Newton will simulate, checks, a rendered view, a recorded rollout.

    wgps inspect STAGE [--object NAME] [--config TOML] [--json] [--validate] [--render PNG]
                 [--record USDA --steps 100] [--section.key VALUE ...]

Examples::

    wgps inspect scenes/task.usda                 # readable summary
    wgps inspect scenes/task.usda --json          # the same as JSON
    wgps inspect scenes/task.usda --validate      # exit 1 with one line per problem
    wgps inspect scenes/task.usda --camera.width 320 --camera.height 240  # any config override
    wgps inspect scenes/task.usda --render view.png
    wgps inspect scenes/task.usda --record rollout.usdc --steps 100   # zero torque under gravity
    wgps inspect scenes/task.usda --object duck   # any catalogue name or mesh file
    wgps inspect runs/mdgps_cylinder/recordings/cylinder.usdc   # a recording: frames, rate, animated prims
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
from PIL import Image

from wgps.config import WorldConfig, load_config
from wgps.errors import WgpsError
from wgps.files import atomic_output
from wgps.scene import stage as scene_stage
from wgps.scene.validate import validate_stage

SHARED = {"config": None}
OVERRIDES = True


def _enum_name(enum, value: int) -> str:
    try:
        return enum(int(value)).name.lower()
    except ValueError:
        return str(value)


def summarise(world) -> dict:
    """The first world of ``world``'s model, as plain data."""
    # deferred: Newton (with Warp) loads only to summarise a built world
    import newton

    m = world.model
    nb = m.body_count // world.num_worlds
    nj = m.joint_count // world.num_worlds
    ns = m.shape_count // world.num_worlds
    labels = list(m.body_label)[:nb]
    mass = m.body_mass.numpy()
    jt = m.joint_type.numpy()
    axes = m.joint_axis.numpy()
    qd_start = m.joint_qd_start.numpy()
    lower, upper = m.joint_limit_lower.numpy(), m.joint_limit_upper.numpy()
    effort = m.joint_effort_limit.numpy()
    arm = m.joint_armature.numpy()
    joints = []
    for j in range(nj):
        dofs = list(range(qd_start[j], qd_start[j + 1]))
        entry = {"name": m.joint_label[j].split("/")[-1], "type": _enum_name(newton.JointType, jt[j])}
        if len(dofs) == 1:
            d = dofs[0]
            entry.update(
                axis=np.round(axes[d].astype(np.float64), 4).tolist(),
                limits=[round(float(lower[d]), 4), round(float(upper[d]), 4)],
                effort=float(effort[d]),
                armature=float(arm[d]),
            )
        joints.append(entry)
    st = m.shape_type.numpy()
    sb = m.shape_body.numpy()
    scale = m.shape_scale.numpy()
    mu = m.shape_material_mu.numpy()
    ke, kd, kf = m.shape_material_ke.numpy(), m.shape_material_kd.numpy(), m.shape_material_kf.numpy()
    flags = m.shape_flags.numpy()
    shapes = []
    for s in range(ns):
        body = int(sb[s])
        shapes.append(
            {
                "label": m.shape_label[s].split("/")[-1] if m.shape_label else str(s),
                "type": _enum_name(newton.GeoType, st[s]),
                "body": labels[body].split("/")[-1] if body >= 0 else "static",
                "size": np.round(scale[s].astype(np.float64), 4).tolist(),
                "mu": round(float(mu[s]), 3),
                "ke": float(ke[s]),
                "kd": float(kd[s]),
                "kf": float(kf[s]),
                "collides": bool(flags[s] & 2),
            }
        )
    task = world.task
    cam = task.camera
    return {
        "stage": str(task.path),
        "worlds": world.num_worlds,
        "bodies": [{"name": labels[b].split("/")[-1], "mass_kg": round(float(mass[b]), 5)} for b in range(nb)],
        "joints": joints,
        "shapes": shapes,
        "camera": {
            "prim": cam.prim_path,
            "position": np.round(cam.camera_to_world[:3, 3], 4).tolist(),
            "forward": np.round(-cam.camera_to_world[:3, 2], 4).tolist(),
            "vertical_fov_deg": round(math.degrees(cam.vertical_fov), 3),
            "resolution": [world.cfg.camera.width, world.cfg.camera.height],
        },
        "table_top_z": round(task.table_top_z, 4),
        "robot": {
            "urdf": task.robot_urdf,
            "base": np.round(task.robot_base[:3, 3], 4).tolist(),
            "initial_q": np.round(task.initial_q, 4).tolist(),
        },
        "object": {
            "name": task.object_name,
            "source": task.object_source,
            "mass_kg": round(task.object_mass, 5),
            "extents_m": np.round(task.object_mesh.extents, 4).tolist(),
            "position": np.round(task.object_placement[:3, 3], 4).tolist(),
        },
        "grasp": {
            "tool_position": np.round(world.grasps[0].tool_pose[:3, 3], 4).tolist(),
            "closing_direction": np.round(world.grasps[0].tool_pose[:3, 1], 4).tolist(),
            "width_m": round(world.grasps[0].width, 4),
        },
    }


def print_summary(s: dict) -> None:
    print(f"stage  {s['stage']}")
    print(f"robot  {s['robot']['urdf']}  base {s['robot']['base']}")
    print(f"       initial q {s['robot']['initial_q']}")
    print(f"table  top at z = {s['table_top_z']} m")
    o = s["object"]
    print(f"object {o['name']} ({o['source']}): {o['mass_kg']} kg, extents {o['extents_m']} m at {o['position']}")
    g = s["grasp"]
    print(f"grasp  tool at {g['tool_position']}, closing along {g['closing_direction']}, width {g['width_m']} m")
    c = s["camera"]
    print(
        f"camera {c['prim']} at {c['position']} looking {c['forward']}, vfov {c['vertical_fov_deg']} "
        f"deg, {c['resolution'][0]}x{c['resolution'][1]} px"
    )
    print("\nbodies")
    for b in s["bodies"]:
        print(f"  {b['name']:<28} {b['mass_kg']:>9.4f} kg")
    print("\njoints")
    for j in s["joints"]:
        extra = ""
        if "axis" in j:
            extra = f" axis {j['axis']} limits {j['limits']} effort {j['effort']:g} armature {j['armature']:g}"
        print(f"  {j['name']:<22} {j['type']:<10}{extra}")
    print("\nshapes (size: box half-extents; cylinder radius, half-height; sphere radius) [m]")
    for sh in s["shapes"]:
        coll = "collider" if sh["collides"] else "visual"
        material = f"mu {sh['mu']:g} ke {sh['ke']:g} kd {sh['kd']:g} kf {sh['kf']:g}" if sh["collides"] else ""
        print(f"  {sh['type']:<11} on {sh['body']:<24} {coll:<8} size {sh['size']} {material}")


def validate(path: Path, cfg: WorldConfig | None = None) -> int:
    """Print one ``invalid:`` line per problem of the stage (and of ``cfg.scene.object`` substituted), or
    ``ok:`` with the camera's resolution (and whether ``cfg.camera`` renders it); the exit status (1: problems)."""
    try:
        stage = scene_stage._open_stage(path)
    except WgpsError as exc:
        print(f"invalid: {exc}")
        return 1
    problems = validate_stage(stage, path)
    if not problems and cfg is not None and cfg.scene.object:
        try:
            scene_stage.load_task(cfg.scene)
        except WgpsError as exc:
            problems.append(str(exc))
    for p in problems:
        print(f"invalid: {p}")
    if problems:
        return 1
    cam = scene_stage._camera(stage)
    if cam.width is None:
        res = "declares no wgps:resolution: images are camera.width x camera.height of the config"
    else:
        res = f"{cam.width}x{cam.height} px"
        if cfg is not None and (cam.width, cam.height) != (cfg.camera.width, cfg.camera.height):
            res += (
                f" (the config renders {cfg.camera.width}x{cfg.camera.height}: run with --camera.width {cam.width} "
                f"--camera.height {cam.height})"
            )
    print(f"ok: {path}")
    print(f"camera {cam.prim_path}: {res}, vertical fov {math.degrees(cam.vertical_fov):.2f} deg")
    return 0


def add_arguments(parser) -> None:
    parser.add_argument("stage", help="task stage (.usda)")
    parser.add_argument("--object", default="", help="substitute the target object (catalogue name or mesh file)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument("--validate", action="store_true", help="check the stage; exit 1 listing the problems")
    parser.add_argument("--render", metavar="PNG", help="write the camera's view of the initial state")
    parser.add_argument("--record", metavar="USDA", help="record a zero-torque rollout as animated USD")
    parser.add_argument("--steps", type=int, default=100, help="control steps to record")


def inspect_recording(path: Path, as_json: bool) -> bool:
    """Summarise ``path`` if it is a rollout recording (a stage with time samples); False if it is not."""
    if path.suffix not in (".usd", ".usda", ".usdc") or not path.is_file():
        return False
    # deferred: the recorder's module loads Newton's viewer, which a task stage does not need here
    from wgps.recording import recording_summary

    rec = recording_summary(path)
    if rec is None:
        return False
    if as_json:
        print(json.dumps(rec, indent=2))
    else:
        print(f"recording {rec['recording']} ({rec['format']}, {rec['bytes'] / 1e6:.1f} MB)")
        print(f"          {rec['frames']} frames at {rec['fps']:g} fps ({rec['seconds']:.2f} s)")
        print(f"          {rec['prims']} prims, {rec['animated_prims']} animated (open it in usdview)")
    return True


def run(args) -> int:
    if not args.validate and inspect_recording(Path(args.stage), args.json):
        return 0
    overrides = [f"scene.stage={args.stage}"] + ([f"scene.object={args.object}"] if args.object else [])
    cfg = load_config(WorldConfig, args.config, overrides + args.overrides)
    if args.validate:
        return validate(Path(args.stage), cfg)
    # deferred: the simulator (Warp, Newton) loads only when the command runs, not for --help
    from wgps.world import World

    world = World(cfg, num_worlds=1)
    summary = summarise(world)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print_summary(summary)
    if args.render:
        with atomic_output(args.render) as tmp:
            Image.fromarray(world.render()[0]).save(tmp)
        print(f"wrote {args.render}", file=sys.stderr if args.json else sys.stdout)
    if args.record:
        # deferred: as above
        from wgps.recording import record_rollout

        record_rollout(world, args.record, np.zeros((args.steps, 1, 7)))
        print(f"wrote {args.record} ({args.steps} steps)", file=sys.stderr if args.json else sys.stdout)
    return 0
