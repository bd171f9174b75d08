"""Evaluate policies and the open-loop planner on objects: success, robustness to pose errors.

    wgps evaluate [--policy RUN_DIR ...] [--split dev|test] [--objects OBJECTS] [--trials 10]
                  [--seed 0] [--out runs/evaluate] [--record DIR] [--pose-error 0,0.01,0.02,0.03,0.05]
                  [--workers N] [--section.key VALUE ...]

Without ``--policy`` the open-loop planner alone is evaluated (``wgps evaluate --objects parts-dev``):
how well the world and the planner grasp a set of parts before any training.

``--split`` (:mod:`wgps.evaluate.splits`) chooses the placements' random stream and the default objects:
``dev`` (the default: the primitives and ``parts-dev``) for every tuning run, ``test`` (the six objects
and ``parts-test``) for the study alone. The dev split refuses the test split's sealed objects.

Each policy runs (its mean action, no noise) on each object over the same N random placements
(offsets up to ``--spread`` m, any yaw), then the grasp routine and its success check: today's
``grasp`` settings (``grasp.judgement``; ``--grasp.KEY VALUE`` to change them), whatever the policy
trained with, so every variant is judged alike. A baseline
row, the open-loop planner, drives the arm by joint PD along a smooth path to the IK solution of
the planned grasping posture: no learned policy, no vision. Writes ``success.md``/``.csv`` (95%
Wilson intervals) and ``success.png`` (heat map). An object the gripper cannot hold (too large,
too flat, out of reach) is reported in its cells, not skipped.

``--objects`` takes catalogue names, mesh/USD paths (anywhere) and generated part sets ("parts-dev",
"parts-test": every part of ``scenes/parts/<set>``). Tables and recordings name an object by its
label: a catalogue name, or a path's file stem (other characters than letters, digits, ``-`` and
``_`` replaced by ``_``, made unique with ``_2``, ``_3``...). A policy is named by its run folder (a file
by its stem, a run's own ``policy.pt`` by its folder), made unique the same way.

``--random-colours`` runs each policy once more on each object, drawn in a random colour per trial
(any hue and saturation, brightness >= 0.25; the same placements), in a column ``<object> (random
colours)``: a policy that finds the object, not its colour, keeps its rate there.

``--pose-error`` gives the planner (and so the policy's target points) an object position wrong
by each offset [m] in a random direction on the table; success against offset for each policy,
for the same policy under each image control of ``--controls``, and for the open-loop baseline, in
``robustness.md``/``.csv``/``.png``, on each object of ``--robust-objects`` (default: the first).
The controls say whether a policy's tolerance of the error comes from its image: ``given-pose``
(the object drawn where the planner was told it is, moved along when it moves: images like the
training ones that agree with the wrong target points) and ``blanked`` (black images, unlike any
it was trained on: a policy may stop short above the part, so its misses say less).

Every result (one policy variant on one object at one pose error) is kept in ``<out>/cells.json``
as soon as it is measured, keyed by the policy file's content, the world configuration, the
object and the trial settings: a killed evaluation resumes where it stopped, and adding a policy
to an evaluation runs only the new policy (``--fresh`` measures everything again). The cells the
cache lacks run on ``--workers`` processes (Ray actors, :mod:`wgps.workers`; default one per core),
as many at a time, each kept as soon as its round ends.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from wgps.config import GraspConfig, WorldConfig, apply_overrides, from_dict, to_dict, with_object
from wgps.cores import learner_threads
from wgps.errors import WgpsError
from wgps.evaluate.baselines import PLANNER, BlankedImage, GivenPoseImage, OpenLoopPlanner
from wgps.evaluate.cache import BLANKED, GIVEN_POSE, RECOLOURED, CellCache, ObjectTrials, file_digest
from wgps.evaluate.options import among_objects, object_list, output_stem, policy_labels, pose_errors
from wgps.evaluate.reports import write_diagnostics, write_robustness, write_success_table
from wgps.evaluate.splits import SPLITS
from wgps.files import atomic_write, writable_folder
from wgps.scene.parts import check_objects

SHARED = {"seed": 0, "out": Path("runs/evaluate"), "workers": None, "ray_address": ""}
OVERRIDES = True

#: ``--controls``: name -> (suffix of the variant's name, wrapper of the policy)
CONTROLS = {"blanked": (BLANKED, BlankedImage), "given-pose": (GIVEN_POSE, GivenPoseImage)}


def _controls(text: str) -> list[str]:
    """The ``--controls`` list, in the order given ('none': no control)."""
    names = [c.strip() for c in text.split(",") if c.strip()]
    if names == ["none"]:
        return []
    stray = [c for c in names if c not in CONTROLS]
    if stray or not names:
        raise WgpsError(f"--controls {text!r}: choose from {', '.join(CONTROLS)} (comma-separated), or 'none'")
    return list(dict.fromkeys(names))


def _offsets(text: str) -> list[float]:
    """The ``--pose-error`` list: finite distances >= 0 [m]."""
    out = []
    for item in text.split(","):
        try:
            v = float(item)
        except ValueError:
            v = math.nan
        if not (math.isfinite(v) and v >= 0):
            raise WgpsError(
                f"--pose-error {text!r}: {item.strip()!r} is not a finite distance >= 0 [m] (e.g. 0,0.01,0.03)"
            )
        out.append(v)
    return out


@dataclasses.dataclass
class _Cell:
    """One variant on one object at one pose error (``robust``: a robustness cell), and what it gave."""

    label: str
    robust: bool
    name: str
    trials: object
    key: str
    controller: object
    offset: float | None
    error: np.ndarray | None
    """[trials, 3] position errors given to the planner [m], or None."""
    rec: Path | None
    colours: np.ndarray | None = None
    """[trials, 3] the colour (sRGB) the object is drawn in per trial, or None: its own."""
    per_trial: list[dict] | None = None
    failure: Exception | None = None

    def description(self) -> str:
        """The cell in words, for messages."""
        return f"the cell {self.name!r} on {self.label} at {100 * (self.offset or 0):g} cm of pose error"


def add_arguments(p) -> None:
    p.add_argument(
        "--policy",
        type=Path,
        action="append",
        default=[],
        help="training run folder (or its policy.pt); repeatable; none: the open-loop planner alone",
    )
    p.add_argument(
        "--split",
        choices=sorted(SPLITS),
        default="dev",
        help="dev: tuning runs (placements from the dev stream, parts-dev); test: the study's sealed split",
    )
    p.add_argument(
        "--objects",
        default=None,
        help="comma-separated catalogue names, mesh/USD paths or part sets (parts-dev, parts-primitives:box, ...); "
        f"default: the split's ({SPLITS['dev'].objects} on dev; {SPLITS['test'].objects} on test)",
    )
    p.add_argument("--trials", type=int, default=10, help="random placements per object")
    p.add_argument("--spread", type=float, default=0.05, help="placement offsets up to this many metres in x and y")
    p.add_argument("--pose-error", default=None, help="comma-separated offsets [m] of the given object position")
    p.add_argument("--robust-objects", default=None, help="objects of --objects for --pose-error (default: the first)")
    p.add_argument(
        "--controls",
        default="blanked,given-pose",
        help=f"comma-separated image controls at each --pose-error: {', '.join(CONTROLS)} (or 'none')",
    )
    p.add_argument(
        "--random-colours",
        action="store_true",
        help="also run each policy with each object drawn in a random colour per trial (column '<object> "
        "(random colours)'), to see whether it finds the object or its colour",
    )
    p.add_argument("--no-baseline", action="store_true", help="leave out the open-loop planner")
    p.add_argument(
        "--record", type=Path, default=None, help="USD recordings of the first trial of each policy on each object"
    )
    p.add_argument("--fresh", action="store_true", help="measure every cell again instead of reusing <out>/cells.json")


def run(args) -> int:
    overrides = args.overrides
    if args.trials < 1:
        raise WgpsError(f"--trials {args.trials}: must be >= 1")
    if not (math.isfinite(args.spread) and args.spread >= 0):
        raise WgpsError(f"--spread {args.spread}: must be a finite distance >= 0 [m]")
    split = SPLITS[args.split]
    objects = object_list(args.objects or split.objects)
    split.check(objects)
    offsets = _offsets(args.pose_error) if args.pose_error else []
    controls = _controls(args.controls)
    robust_objects = among_objects(args.robust_objects, objects) if args.robust_objects else objects[:1]
    writable_folder(args.out, "--out")
    if args.record:
        writable_folder(args.record, "--record")
    if not args.policy and args.no_baseline:
        raise WgpsError("nothing to evaluate: give --policy, or leave out --no-baseline to evaluate the planner")
    # deferred: torch and the simulator (Warp) load after the options are checked, not for --help
    from wgps.policy.policy import camera_mismatch, load_policy, policy_file
    from wgps.workers import Pool

    policies = [(label, *load_policy(r)) for label, r in zip(policy_labels(args.policy), args.policy)]
    # The world of the first policy's training, with today's grasp routine and judgement (the evaluation's
    # protocol, not the policy's: every variant is judged alike); the planner alone runs on the default world.
    base_cfg = dataclasses.replace(policies[0][2], grasp=GraspConfig()) if policies else WorldConfig().validate()
    if overrides:
        base_cfg = from_dict(WorldConfig, apply_overrides(to_dict(base_cfg), overrides)).validate()
    import torch  # deferred: as above

    # deferred: as above
    from wgps.grasp.planner import GraspError
    from wgps.recording import recording_path
    from wgps.scene.feasibility import check_task
    from wgps.scene.stage import load_task
    from wgps.world import random_colours, random_conditions

    check_objects(objects, base_cfg.scene)
    view = load_task(base_cfg.scene).camera.view() if policies else None  # the planner sees no image
    for (_, pol, _), run in zip(policies, args.policy):
        why = camera_mismatch(pol.camera, view)
        if why:
            raise WgpsError(
                f"--policy {run}: {why} ({base_cfg.scene.stage}); evaluate it on a stage with its camera "
                f"(--scene.stage) or train it again"
            )

    used: set[str] = set()
    labels = {obj: output_stem(obj, used) for obj in objects}
    torch.set_num_threads(learner_threads())
    conditions = random_conditions(args.trials, args.spread, split.placements_rng(args.seed))
    colours = random_colours(args.trials, 1.0, split.colours_rng(args.seed)) if args.random_colours else None
    # (name, controller, digest of what it is): the digest keys the cache
    variants = [(name, pol, file_digest(policy_file(run))) for (name, pol, _), run in zip(policies, args.policy)]
    if not args.no_baseline:
        variants.append((PLANNER, OpenLoopPlanner(), PLANNER))
    cache = CellCache(args.out / "cells.json", fresh=args.fresh)
    trial_settings = {"trials": args.trials, "seed": args.seed, "split": split.name, "spread_m": args.spread}
    t0 = time.perf_counter()
    # Every cell in table order; those the cache lacks are measured on the pool.
    cells = []
    for obj, label in labels.items():
        ocfg = with_object(base_cfg, obj)
        check_task(ocfg, conditions, what=f"--objects {obj}")  # before any cell is measured
        trials = ObjectTrials(ocfg, conditions, cache, trial_settings)
        for name, pol, digest in variants:
            rec = recording_path(args.record, name, label) if args.record else None
            cells.append(_Cell(label, False, name, trials, trials.cell_key(name, digest, None), pol, None, None, rec))
        if colours is not None:
            for name, pol, digest in variants:
                if name != PLANNER:  # the planner sees no image: its row says so
                    key = trials.cell_key(name, digest, None, recoloured=True)
                    cells.append(
                        _Cell(f"{label} {RECOLOURED}", False, name, trials, key, pol, None, None, None, colours)
                    )
        if obj in robust_objects and offsets:
            for offset in offsets:
                err = pose_errors(args.trials, offset, split.pose_error_rng(args.seed, offset))
                for name, pol, digest in variants:
                    pairs = [(name, pol)]
                    if name != PLANNER:
                        pairs += [(f"{name} {CONTROLS[c][0]}", CONTROLS[c][1](pol)) for c in controls]
                    for variant, ctrl in pairs:
                        key = trials.cell_key(variant, digest, offset)
                        cells.append(_Cell(label, True, variant, trials, key, ctrl, offset, err, None))
    todo = []
    for c in cells:
        c.per_trial = None if c.rec is not None else c.trials.cached(c.key)  # a recording is always measured
        if c.per_trial is None:
            todo.append(c)
    pool = Pool(base_cfg, args.workers, args.ray_address, log_to_driver=args.verbose)
    bar = tqdm(total=len(cells), initial=len(cells) - len(todo), desc="evaluating", unit="run")
    try:
        for i in range(0, len(todo), pool.workers):  # a batch per round: each cell is kept as soon as it is measured
            batch = todo[i : i + pool.workers]
            jobs = [c.trials.job(c.controller, c.error, c.rec, c.colours, c.description()) for c in batch]
            for c, r in zip(batch, pool.run(jobs)):
                c.failure = r.error
                if r.error is None:
                    c.per_trial = r.trials.per_trial()
                    c.trials.store(c.key, c.name, c.offset, c.per_trial)
                bar.update(1)
    finally:
        pool.close()
    # An object the planner cannot grasp is a row per variant with the reason, and has no robustness cells.
    # Keyed by the object's trials, which its cells in every colour share.
    ungraspable = {c.trials: c.failure for c in cells if not c.robust and isinstance(c.failure, GraspError)}
    rows, robust = [], []
    for c in cells:
        if c.trials in ungraspable:
            if not c.robust:
                note = f"cannot grasp: {ungraspable[c.trials]}"
                rows.append({"policy": c.name, "object": c.label, "successes": 0, "trials": 0, "note": note})
        elif c.failure is not None and c.robust:
            raise c.failure
        elif c.failure is not None:
            note = f"cannot run: {c.failure}"
            rows.append({"policy": c.name, "object": c.label, "successes": 0, "trials": 0, "note": note})
        elif not c.robust:
            rows.append(
                {
                    "policy": c.name,
                    "object": c.label,
                    "successes": sum(t["success"] for t in c.per_trial),
                    "trials": args.trials,
                    "note": "",
                    "per_trial": c.per_trial,
                }
            )
        else:
            robust.append(
                {
                    "object": c.label,
                    "variant": c.name,
                    "offset_m": c.offset,
                    "successes": sum(t["success"] for t in c.per_trial),
                    "trials": args.trials,
                    "per_trial": c.per_trial,
                }
            )
    bar.close()
    if colours is not None and not args.no_baseline:
        for label in labels.values():
            rows.append(
                {
                    "policy": PLANNER,
                    "object": f"{label} {RECOLOURED}",
                    "successes": 0,
                    "trials": 0,
                    "note": "sees no image",
                }
            )
    table = write_success_table(rows, args.out)
    print(table)
    if robust:
        print("\nrobustness:\n" + write_robustness(robust, args.out))
    print("\nwhy trials failed (per cell):\n" + write_diagnostics(rows, robust, args.out))
    meta = {
        "policies": [str(r) for r in args.policy],
        "objects": objects,
        "trials": args.trials,
        "seed": args.seed,
        "split": split.name,
        "spread_m": args.spread,
        "pose_errors_m": offsets,
        "robust_objects": robust_objects,
        "seconds": time.perf_counter() - t0,
    }
    atomic_write(args.out / "evaluation.json", json.dumps(meta, indent=1))
    print(
        f"wrote {args.out}/success.md, .csv, .png"
        + (", robustness.*" if robust else "")
        + ", diagnostics.md, trials.csv"
        + f" in {meta['seconds']:.0f} s"
        f" ({cache.measured} results measured, {cache.reused} reused from {cache.path})"
    )
    return 0
