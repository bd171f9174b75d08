"""Evaluate trained policies on objects: ``python -m wgps.evaluate --policy RUN_DIR [--policy RUN_DIR ...]``.

    python -m wgps.evaluate --policy runs/mdgps_cylinder --objects cylinder,cube,sphere,duck,nut,mechanical_part \\
        --trials 10 [--seed 0] [--out runs/evaluate] [--record DIR] [--pose-error 0,0.01,0.02,0.03,0.05]

Each policy runs (its mean action, no noise) on each object over the same N random placements
(offsets up to ``--spread`` m, any yaw), then the grasp routine and its success check. A baseline
row, the open-loop planner, drives the arm by joint PD along a smooth path to the IK solution of
the planned grasping posture: no learned policy, no vision. Writes ``success.md``/``.csv`` (95%
Wilson intervals) and ``success.png`` (heat map). An object the gripper cannot hold (too large,
too flat, out of reach) is reported in its cells, not skipped.

``--pose-error`` gives the planner (and so the policy's target points) an object position wrong
by each offset [m] in a random direction on the table; success against offset for each policy,
for the same policy with its image blanked, and for the open-loop baseline, in
``robustness.md``/``.csv``/``.png``.

Every result (one policy variant on one object at one pose error) is kept in ``<out>/cells.json``
as soon as it is measured, keyed by the policy file's content, the world configuration, the
object and the trial settings: a killed evaluation resumes where it stopped, and adding a policy
to an evaluation runs only the new policy (``--fresh`` measures everything again).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import hashlib
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from wgps.config import ConfigError, WorldConfig, from_dict, split_cli_overrides
from wgps.errors import WgpsError, cli_main

BASELINE = "open-loop planner"


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a success rate."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def policy_file(run: Path) -> Path:
    """A training run folder's policy.pt, or the file itself."""
    return run / "policy.pt" if run.is_dir() else run


def load_policy(run: Path):
    """(GaussianPolicy, WorldConfig) from a training run folder's policy.pt."""
    import torch

    from wgps.policy.networks import PolicyNet
    from wgps.policy.policy import GaussianPolicy

    path = policy_file(run)
    if not path.is_file():
        raise WgpsError(f"no trained policy at {path} (train one with python -m wgps.train)")
    try:
        saved = torch.load(path, map_location="cpu", weights_only=False)
        cfg = from_dict(WorldConfig, saved["config"])
    except ConfigError:
        raise
    except Exception as exc:  # noqa: BLE001 -- whatever makes the file unreadable is the user's to see
        raise WgpsError(f"cannot read policy {path}: {exc}") from None
    policy = GaussianPolicy(PolicyNet(cfg.camera.height))
    policy.load_state_dict(saved["policy"])
    policy.noise_scale = 0.0
    return policy, cfg


class BlindPolicy:
    """The policy with its visual input removed: every image is black."""

    needs_image = True

    def __init__(self, policy):
        self.policy = policy
        self.noise_scale = 0.0

    def act(self, x, t, noise=None, image=None):
        return self.policy.act(x, t, None, image=np.zeros_like(image))


class JointPathController:
    """Joint PD along a minimum-jerk path from the initial pose to ``q_goal [W, 7]`` (then a hold)."""

    def __init__(self, q0: np.ndarray, q_goal: np.ndarray, T: int, inertia: np.ndarray, reach_fraction: float = 0.6, omega: float = 8.0):
        s = np.clip(np.arange(T) / max(1.0, reach_fraction * T), 0.0, 1.0)
        blend = 10 * s**3 - 15 * s**4 + 6 * s**5  # [T]
        self.q_ref = q0[None, None] + blend[None, :, None] * (q_goal - q0)[:, None]  # [W, T, 7]
        self.kp, self.kd = inertia * omega**2, 2.0 * omega * inertia
        self.T = T

    def act(self, x: np.ndarray, t: int, noise=None) -> np.ndarray:
        return self.kp * (self.q_ref[:, t] - x[:, :7]) - self.kd * x[:, 7:14]


def _pose_errors(trials: int, offset: float, rng: np.random.Generator) -> np.ndarray:
    angle = rng.uniform(0.0, 2 * np.pi, trials)
    return offset * np.stack([np.cos(angle), np.sin(angle), np.zeros(trials)], axis=1)


def run_trials(world, controller, conditions: np.ndarray, pose_error: np.ndarray | None, rng, recorder_path: Path | None = None) -> np.ndarray:
    """[W] grasp success of ``controller`` (a policy, or None for the open-loop planner) from ``conditions``."""
    from wgps.recording import Recorder
    from wgps.sampling import sample

    world.reset(conditions, object_pose_error=pose_error)
    if controller is None:
        from wgps.ik import solve_tool_ik

        q_goal = solve_tool_ik(world, np.stack([g.tool_pose for g in world.grasps]))
        controller = JointPathController(world.initial_q, q_goal, world.cfg.sim.horizon, np.diag(world.mass_matrix()[0]))
    rec = None
    if recorder_path is not None:
        rec = world.recorder = Recorder(world, recorder_path, visible_worlds=1)
    try:
        sample(world, controller, conditions, np.zeros(len(conditions), dtype=int), rng, object_pose_error=pose_error)
        return world.grasp().success
    finally:
        world.recorder = None
        if rec is not None:
            rec.close()


class CellCache:
    """Measured cells in a JSON file, written atomically after each one."""

    def __init__(self, path: Path, fresh: bool = False):
        self.path = path
        self.cells: dict[str, dict] = {}
        self.reused = self.measured = 0
        if path.is_file() and not fresh:
            try:
                self.cells = json.loads(path.read_text())
            except (OSError, ValueError):
                self.cells = {}  # a damaged cache only costs a re-measurement

    def get(self, key: str) -> list[bool] | None:
        cell = self.cells.get(key)
        self.reused += cell is not None
        return None if cell is None else [bool(v) for v in cell["success"]]

    def put(self, key: str, description: dict, success: np.ndarray) -> None:
        self.measured += 1
        self.cells[key] = {**description, "success": [bool(v) for v in success]}
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.cells, indent=1))
        os.replace(tmp, self.path)


def _digest(*parts) -> str:
    h = hashlib.sha256()
    for part in parts:
        h.update(part if isinstance(part, bytes) else json.dumps(part, sort_keys=True).encode())
    return h.hexdigest()[:16]


def _file_digest(path: Path) -> str:
    return _digest(path.read_bytes())


def _world_digest(cfg: WorldConfig) -> str:
    """What a trial's outcome depends on besides the controller: the world's sections of the config."""
    from wgps.config import to_dict

    d = to_dict(cfg)
    return _digest({k: d[k] for k in ("scene", "sim", "gripper", "grasp", "camera")})


def _object_digest(obj: str) -> str:
    path = Path(obj)
    return _file_digest(path) if path.is_file() else obj


class ObjectTrials:
    """The trials on one object: results come from the cache, or from a World built on first need."""

    def __init__(self, cfg: WorldConfig, conditions: np.ndarray, cache: CellCache, trial_settings: dict, rng):
        self.cfg, self.conditions, self.cache, self.rng = cfg, conditions, cache, rng
        self.trial_settings = trial_settings
        self.key = (_world_digest(cfg), _object_digest(cfg.scene.object), trial_settings)
        self.world = None

    def measure(self, name: str, digest: str, controller, offset: float | None, pose_error=None, recorder_path=None) -> np.ndarray:
        """[W] grasp success of one variant (``digest`` names what it is) at one pose error."""
        from wgps.world import World

        key = _digest(self.key, digest, name.endswith("(image blanked)"), offset)
        hit = None if recorder_path is not None else self.cache.get(key)
        if hit is not None:
            return np.array(hit)
        if self.world is None:
            self.world = World(self.cfg, num_worlds=len(self.conditions))
        success = run_trials(self.world, controller, self.conditions, pose_error, self.rng, recorder_path)
        self.cache.put(key, {"variant": name, "object": self.cfg.scene.object, "offset_m": offset, **self.trial_settings}, success)
        return success


def _label(run: Path) -> str:
    return run.name if run.is_dir() else run.stem


def write_success_table(rows: list[dict], out: Path) -> str:
    """success.csv, success.md and success.png from rows {policy, object, successes, trials, note}."""
    with open(out / "success.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["policy", "object", "successes", "trials", "success_rate", "ci95_low", "ci95_high", "note"])
        for r in rows:
            lo, hi = wilson(r["successes"], r["trials"])
            rate = r["successes"] / r["trials"] if r["trials"] else float("nan")
            w.writerow([r["policy"], r["object"], r["successes"], r["trials"], f"{rate:.3f}", f"{lo:.3f}", f"{hi:.3f}", r["note"]])
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    objects = list(dict.fromkeys(r["object"] for r in rows))
    cell = {(r["policy"], r["object"]): r for r in rows}
    lines = ["| policy | " + " | ".join(objects) + " |", "|---" * (len(objects) + 1) + "|"]
    grid = np.full((len(policies), len(objects)), np.nan)
    for i, p in enumerate(policies):
        parts = []
        for j, o in enumerate(objects):
            r = cell[(p, o)]
            if r["trials"] == 0:
                parts.append(r["note"])
                continue
            lo, hi = wilson(r["successes"], r["trials"])
            grid[i, j] = r["successes"] / r["trials"]
            parts.append(f"{grid[i, j]:.0%} [{lo:.0%}, {hi:.0%}] ({r['successes']}/{r['trials']})")
        lines.append(f"| {p} | " + " | ".join(parts) + " |")
    table = "\n".join(lines)
    (out / "success.md").write_text("Grasp success (95% Wilson interval, successes/trials)\n\n" + table + "\n")
    _heatmap(grid, policies, objects, out / "success.png")
    return table


def _heatmap(grid: np.ndarray, policies: list[str], objects: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(1.6 * len(objects) + 2.5, 0.6 * len(policies) + 1.5))
    im = ax.imshow(np.nan_to_num(grid, nan=-0.1), vmin=0.0, vmax=1.0, cmap="viridis")
    ax.set_xticks(range(len(objects)), objects, rotation=30, ha="right")
    ax.set_yticks(range(len(policies)), policies)
    for i in range(len(policies)):
        for j in range(len(objects)):
            ax.text(j, i, "n/a" if np.isnan(grid[i, j]) else f"{grid[i, j]:.0%}", ha="center", va="center", color="w")
    fig.colorbar(im, ax=ax, label="grasp success")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_robustness(rows: list[dict], out: Path) -> str:
    """robustness.csv/.md/.png from rows {variant, offset_m, successes, trials}."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(out / "robustness.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["variant", "offset_m", "successes", "trials", "success_rate", "ci95_low", "ci95_high"])
        for r in rows:
            lo, hi = wilson(r["successes"], r["trials"])
            w.writerow([r["variant"], r["offset_m"], r["successes"], r["trials"], f"{r['successes'] / max(1, r['trials']):.3f}", f"{lo:.3f}", f"{hi:.3f}"])
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    offsets = sorted({r["offset_m"] for r in rows})
    lines = ["| variant | " + " | ".join(f"{100 * o:.0f} cm" for o in offsets) + " |", "|---" * (len(offsets) + 1) + "|"]
    fig, ax = plt.subplots(figsize=(6, 4))
    for v in variants:
        vr = sorted((r for r in rows if r["variant"] == v), key=lambda r: r["offset_m"])
        rate = [r["successes"] / max(1, r["trials"]) for r in vr]
        ci = np.array([wilson(r["successes"], r["trials"]) for r in vr])
        x = [100 * r["offset_m"] for r in vr]
        ax.plot(x, rate, "o-", label=v)
        ax.fill_between(x, ci[:, 0], ci[:, 1], alpha=0.15)
        lines.append(f"| {v} | " + " | ".join(f"{r['successes']}/{r['trials']} ({rt:.0%})" for r, rt in zip(vr, rate)) + " |")
    ax.set_xlabel("error of the given object position [cm]")
    ax.set_ylabel("grasp success")
    ax.set_ylim(-0.05, 1.05)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "robustness.png", dpi=110)
    plt.close(fig)
    table = "\n".join(lines)
    (out / "robustness.md").write_text("Grasp success against the error of the given object pose (successes/trials)\n\n" + table + "\n")
    return table


@cli_main
def main(argv: list[str] | None = None) -> int:
    argv, overrides = split_cli_overrides(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", type=Path, action="append", required=True, help="training run folder (or its policy.pt); repeatable")
    p.add_argument("--objects", default="cylinder,cube,sphere,duck,nut,mechanical_part", help="comma-separated catalogue names or mesh paths")
    p.add_argument("--trials", type=int, default=10, help="random placements per object")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--spread", type=float, default=0.05, help="placement offsets up to this many metres in x and y")
    p.add_argument("--pose-error", default=None, help="comma-separated offsets [m] of the given object position")
    p.add_argument("--no-baseline", action="store_true", help="leave out the open-loop planner")
    p.add_argument("--out", type=Path, default=Path("runs/evaluate"))
    p.add_argument("--record", type=Path, default=None, help="USD recordings of the first trial of each policy on each object")
    p.add_argument("--fresh", action="store_true", help="measure every cell again instead of reusing <out>/cells.json")
    args = p.parse_args(argv)
    if args.trials < 1:
        raise WgpsError("--trials must be >= 1")
    objects = [o.strip() for o in args.objects.split(",") if o.strip()]
    offsets = [float(v) for v in args.pose_error.split(",")] if args.pose_error else []
    policies = [(_label(r), *load_policy(r)) for r in args.policy]
    base_cfg = policies[0][2]
    if overrides:
        from wgps.config import apply_overrides, to_dict

        base_cfg = from_dict(WorldConfig, apply_overrides(to_dict(base_cfg), overrides)).validate()
    import torch
    from tqdm import tqdm

    from wgps.grasp.planner import GraspError
    from wgps.recording import recording_path
    from wgps.scene.objects import resolve_object
    from wgps.world import random_conditions

    for obj in objects:  # a wrong name or a missing mesh fails before any work
        resolve_object(obj, base_cfg.scene.object_scale, base_cfg.scene.object_mass)

    torch.set_num_threads(2)
    args.out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    conditions = random_conditions(args.trials, args.spread, rng)
    # (name, controller, digest of what it is): the digest keys the cache
    variants = [(name, pol, _file_digest(policy_file(run))) for (name, pol, _), run in zip(policies, args.policy)]
    if not args.no_baseline:
        variants.append((BASELINE, None, "open-loop planner"))
    cache = CellCache(args.out / "cells.json", fresh=args.fresh)
    trial_settings = {"trials": args.trials, "seed": args.seed, "spread_m": args.spread}
    rows, robust = [], []
    t0 = time.perf_counter()
    jobs = len(objects) * len(variants) + len(offsets) * (2 * len(policies) + (0 if args.no_baseline else 1))
    bar = tqdm(total=jobs, desc="evaluating", unit="run")
    for obj in objects:
        ocfg = dataclasses.replace(base_cfg, scene=dataclasses.replace(base_cfg.scene, object=obj))
        trials = ObjectTrials(ocfg, conditions, cache, trial_settings, rng)
        try:
            for name, pol, digest in variants:
                rec = recording_path(args.record, name, obj) if args.record else None
                try:
                    success = trials.measure(name, digest, pol, None, recorder_path=rec)
                    rows.append({"policy": name, "object": obj, "successes": int(success.sum()), "trials": args.trials, "note": ""})
                except GraspError:
                    raise
                except WgpsError as exc:
                    rows.append({"policy": name, "object": obj, "successes": 0, "trials": 0, "note": f"cannot run: {exc}"})
                bar.update(1)
        except GraspError as exc:
            done = sum(r["object"] == obj for r in rows)
            rows = [r for r in rows if r["object"] != obj]
            rows += [{"policy": v, "object": obj, "successes": 0, "trials": 0, "note": f"cannot grasp: {exc}"} for v, _, _ in variants]
            bar.update(len(variants) - done)
            continue
        if obj == objects[0] and offsets:  # robustness on the first object
            for offset in offsets:
                err = _pose_errors(args.trials, offset, np.random.default_rng(args.seed + 1000 + int(1e4 * offset)))
                for name, pol, digest in variants:
                    pairs = [(BASELINE, None)] if pol is None else [(name, pol), (f"{name} (image blanked)", BlindPolicy(pol))]
                    for label, ctrl in pairs:
                        s = trials.measure(label, digest, ctrl, offset, err)
                        robust.append({"variant": label, "offset_m": offset, "successes": int(s.sum()), "trials": args.trials})
                        bar.update(1)
    bar.close()
    table = write_success_table(rows, args.out)
    print(table)
    if robust:
        print(f"\nrobustness on {objects[0]}:\n" + write_robustness(robust, args.out))
    meta = {"policies": [str(r) for r in args.policy], "objects": objects, "trials": args.trials, "seed": args.seed, "spread_m": args.spread, "pose_errors_m": offsets, "seconds": time.perf_counter() - t0}
    (args.out / "evaluation.json").write_text(json.dumps(meta, indent=1))
    print(f"wrote {args.out}/success.md, .csv, .png" + (", robustness.*" if robust else "") + f" in {meta['seconds']:.0f} s"
          f" ({cache.measured} results measured, {cache.reused} reused from {cache.path})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
