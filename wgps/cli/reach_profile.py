"""Where a policy's episodes end against the grasps: does it follow each part's grasp height?

    wgps reach-profile --policy results/policies/primitives.pt
                       [--objects cylinder,cube,sphere,nut,parts-primitives] [--trials 6]
                       [--seed 0] [--spread 0.05] [--out runs/reach_profile]

``--objects`` takes what ``wgps evaluate`` takes (catalogue names, mesh/USD paths, part sets).
Each object gets ``--trials`` random placements (``random_conditions`` from ``--seed``, as the
evaluation draws them) and the policy's noise-free episodes, with no grasp routine. Per object: the
grasp centre's planned height above the table, and the mean offset of the 3 gripper points from their
targets, z and xy [cm], at steps 30, 50, 70, 90 and the last (a steady offset is the policy's; one
still shrinking at the end, the horizon's). Over the objects, a line fitted to the final height
against the planned height: slope 1 is a policy that follows the height, slope 0 one that goes to
the same height whatever the part.

Writes ``reach_profile.md`` and ``reach_profile.csv`` to ``--out`` and prints the Markdown.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
from tqdm import tqdm

from wgps.config import with_object
from wgps.errors import WgpsError
from wgps.evaluate.options import object_list
from wgps.files import atomic_output, atomic_write, writable_folder
from wgps.scene.parts import check_objects

SHARED = {"seed": 0, "out": Path("runs/reach_profile")}

STEPS = (30, 50, 70, 90, -1)


def profile(policy, cfg, obj: str, conditions: np.ndarray) -> dict:
    """One object's row: planned grasp height and the gripper points' z / xy offsets at STEPS [cm]."""
    # deferred: the simulator (Warp, Newton) loads only when the command runs, not for --help
    from wgps.cost import EEF
    from wgps.sampling import sample
    from wgps.world import World

    W = len(conditions)
    world = World(with_object(cfg, obj), num_worlds=W)
    x = sample(world, policy, conditions, np.zeros(W, dtype=int), np.random.default_rng(0), noisy=False).x
    e = x[..., EEF].reshape(W, x.shape[1], 3, 3)  # [W, T, point, xyz] gripper points minus their targets [m]
    z = 100 * e[..., 2].mean(axis=-1)  # [W, T] cm
    xy = 100 * np.linalg.norm(e[..., :2], axis=-1).mean(axis=-1)
    row = {"object": Path(obj).stem, "grasp_height_cm": 100 * np.mean([g.height for g in world.true_grasps])}
    for t in STEPS:
        label = "end" if t == -1 else f"t{t}"
        row[f"z_{label}_cm"] = float(z[:, t].mean())
        row[f"xy_{label}_cm"] = float(xy[:, t].mean())
    return row


def add_arguments(p) -> None:
    p.add_argument("--policy", type=Path, required=True, help="a policy.pt or the run folder holding one")
    p.add_argument("--objects", default="cylinder,cube,sphere,nut,parts-primitives", help="comma-separated")
    p.add_argument("--trials", type=int, default=6, help="random placements per object")
    p.add_argument("--spread", type=float, default=0.05, help="largest placement offset in x and y [m]")
    # --seed: of the placements


def run(args) -> int:
    writable_folder(args.out, "--out")  # before the episodes
    # deferred: torch and the simulator load only when the command runs, not for --help
    import torch

    # deferred: as above
    from wgps.policy.policy import load_policy
    from wgps.scene.feasibility import check_task
    from wgps.world import random_conditions

    if args.trials < 1:
        raise WgpsError(f"--trials must be at least 1, got {args.trials}")
    policy, cfg = load_policy(args.policy)
    objects = object_list(args.objects)
    check_objects(objects, cfg.scene)
    torch.set_num_threads(1)
    conditions = random_conditions(args.trials, args.spread, np.random.default_rng(args.seed))
    for obj in objects:  # every object's task before the first episode
        check_task(with_object(cfg, obj), conditions, what=f"--objects {obj}")
    rows = [profile(policy, cfg, obj, conditions) for obj in tqdm(objects, desc="episodes", unit="object")]
    planned = np.array([r["grasp_height_cm"] for r in rows])
    final = planned + np.array([r["z_end_cm"] for r in rows])
    fit = ""
    if np.ptp(planned) > 1e-6:
        slope, intercept = np.polyfit(planned, final, 1)
        fit = f"final height = {intercept:.2f} cm + {slope:.2f} x planned height ({len(rows)} objects)"
    cols = list(rows[0])
    lines = [
        f"Gripper points' mean offset from their targets [cm], {args.trials} placements per object, "
        f"policy {args.policy}",
        "",
        "| " + " | ".join(cols) + " |",
        "|" + "---|" * len(cols),
    ]
    lines += ["| " + " | ".join(r["object"] if c == "object" else f"{r[c]:.2f}" for c in cols) + " |" for r in rows]
    if fit:
        lines += ["", fit]
    text = "\n".join(lines) + "\n"
    atomic_write(args.out / "reach_profile.md", text)
    with atomic_output(args.out / "reach_profile.csv") as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
    print(text + f"wrote {args.out}/reach_profile.md, .csv")
    return 0
