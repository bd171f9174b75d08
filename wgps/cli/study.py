"""Reproduce the study: train the seven training sets, then run its experiments; resumable.

    wgps study [--trials 20] [--part-trials 10] [--sets cylinder,cube,...] [--runs runs/study] [--out results]
               [--split test] [--dynamics KIND] [--workers N]

1. Trains ``configs/mdgps_<set>.toml`` for each set (cylinder, cube, sphere, each pair, all three)
   into ``<runs>/<set>`` (``wgps train``); a set whose run already finished is skipped, a killed one
   resumes.
2. Generalisation: every policy (and the open-loop planner) on the six objects, ``--trials``
   random placements each -> ``<out>/success.{md,csv,png}``, ``diagnostics.md``, ``trials.csv``.
3. Robustness: the all-primitives policy and the best pair (the pair set with the most successes
   pooled over the novel objects), sighted, with the image blanked and with the object drawn at the
   given pose (``wgps evaluate --controls``), and the planner, with the
   given object position wrong by 0-5 cm, on the cylinder and on the nut ->
   ``<out>/robustness/robustness.{md,csv,png}``.
4. Unseen parts: every policy and the planner on the 14 generated test parts (``parts-test``),
   ``--part-trials`` random placements each -> ``<out>/parts_test/``.
5. The descent's share: the all-primitives policy and the planner on the six objects with the grasp
   routine's descent off (``--grasp.descend false``) -> ``<out>/descent_off/``.

Every evaluation runs on ``--split`` (default ``test``, the sealed split, :mod:`wgps.evaluate.splits`):
once per study, never to choose a default. ``--split dev`` runs the same cells on the dev stream's
placements, with ``parts-dev`` for the unseen parts, for the dev figures beside the study's.

Each step is a ``wgps`` command in its own process (printed before it runs), with this command's
``--workers``, ``--ray-address`` and ``--verbose``. Every measured cell is kept in ``cells.json`` (see
``wgps evaluate``): a rerun after a kill, or after training more sets, measures only what is new.
Writes ``<out>/README.md``: the commits the policies were trained at, the configs, the commands and
the wall time; a hand-written ``<out>/DISCUSSION.md``, if present, is linked and left alone.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import time
from pathlib import Path

from wgps.config import DynamicsConfig, resolve_path
from wgps.dynamics import KINDS
from wgps.errors import WgpsError
from wgps.files import atomic_write

SHARED = {"out": Path("results"), "workers": None, "ray_address": ""}
USES_WARP = False

SETS = ("cylinder", "cube", "sphere", "cylinder_cube", "cylinder_sphere", "cube_sphere", "primitives")
OBJECTS = "cylinder,cube,sphere,duck,nut,mechanical_part"
NOVEL = ("duck", "nut", "mechanical_part")
ROBUST_OBJECTS = "cylinder,nut"
POSE_ERRORS = "0,0.01,0.02,0.03,0.05"
#: On the dev split: the primitives (the novel objects are sealed), and the cylinder with a dev part for robustness.
DEV_OBJECTS = "cylinder,cube,sphere"
DEV_ROBUST_OBJECTS = "cylinder,scenes/parts/dev/dev_nut_0.usda"


def add_arguments(p) -> None:

    p.add_argument("--sets", default=",".join(SETS), help="training sets (configs/mdgps_<set>.toml), comma-separated")
    p.add_argument("--trials", type=int, default=20, help="placements per object in steps 2 and 3")
    p.add_argument("--part-trials", type=int, default=10, help="placements per generated test part (0: skip)")
    p.add_argument("--runs", type=Path, default=Path("runs/study"), help="folder of the training runs")
    p.add_argument("--split", choices=("dev", "test"), default="test", help="the evaluation split (see wgps evaluate)")
    p.add_argument(
        "--dynamics", default=DynamicsConfig().kind, choices=list(KINDS), help="dynamics.kind of the training"
    )


def best_pair(success_csv: Path, sets: list[str]) -> str | None:
    """The pair set (a name with "_") with the most successes pooled over the novel objects, or None."""
    pooled: dict[str, int] = {}
    with open(success_csv) as f:
        for row in csv.DictReader(f):
            if row["policy"] in sets and "_" in row["policy"] and row["object"] in NOVEL:
                pooled[row["policy"]] = pooled.get(row["policy"], 0) + int(row["successes"])
    return max(pooled, key=pooled.get) if pooled else None


def _step(command: str, *arguments: str, shared: list[str]) -> None:
    """``wgps COMMAND ARGUMENTS`` in its own process; a failure ends the study."""
    shown = " ".join(["wgps", command, *arguments])
    print(f"+ {shown}", flush=True)
    r = subprocess.run([sys.executable, "-m", "wgps", command, *arguments, *shared], check=False)
    if r.returncode != 0:
        raise WgpsError(f"step failed ({r.returncode}): {shown}")


def run(args) -> int:

    sets = [s.strip() for s in args.sets.split(",") if s.strip()]
    configs = {s: resolve_path(f"configs/mdgps_{s}.toml") for s in sets}
    unknown = [s for s, path in configs.items() if not path.is_file()]
    if unknown:
        raise WgpsError(f"no config for training set(s) {unknown}: expected configs/mdgps_<set>.toml")
    shared = ["--workers", str(args.workers)] + (["--ray-address", args.ray_address] if args.ray_address else [])
    shared += ["--verbose"] if args.verbose else []
    t0 = time.perf_counter()
    for s in sets:
        out = args.runs / s
        if (out / "result.json").is_file():
            print(f"{s}: trained already ({out})")
            continue
        resume = ["--resume"] if (out / "checkpoint.pkl").is_file() else []
        _step(
            "train", "--config", str(configs[s]), "--dynamics", args.dynamics, "--out", str(out), *resume, shared=shared
        )
    t_train = time.perf_counter() - t0
    policies = [arg for s in sets for arg in ("--policy", str(args.runs / s))]

    def evaluate(*arguments: str) -> None:
        _step("evaluate", "--split", args.split, *arguments, shared=shared)

    six = OBJECTS if args.split == "test" else DEV_OBJECTS
    parts = "parts-test" if args.split == "test" else "parts-dev"
    robust_objects = ROBUST_OBJECTS if args.split == "test" else DEV_ROBUST_OBJECTS

    evaluate(*policies, "--objects", six, "--trials", str(args.trials), "--out", str(args.out))
    robust = [s for s in ("primitives", best_pair(args.out / "success.csv", sets)) if s in sets]
    robust_out = args.out / "robustness"
    if robust:
        evaluate(
            *(arg for s in robust for arg in ("--policy", str(args.runs / s))),
            "--objects",
            robust_objects,
            "--robust-objects",
            robust_objects,
            "--trials",
            str(args.trials),
            "--pose-error",
            POSE_ERRORS,
            "--out",
            str(robust_out),
        )
    parts_out = args.out / "parts_test"
    if args.part_trials > 0:
        evaluate(*policies, "--objects", parts, "--trials", str(args.part_trials), "--out", str(parts_out))
    if "primitives" in sets:
        evaluate(
            *("--policy", str(args.runs / "primitives")),
            *("--objects", six, "--trials", str(args.trials), "--grasp.descend", "false"),
            *("--out", str(args.out / "descent_off")),
        )
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=Path(__file__).parent, capture_output=True, text=True, check=False
    ).stdout.strip()
    seconds = {"training": t_train, "total": time.perf_counter() - t0}
    results = {s: json.loads((args.runs / s / "result.json").read_text()) for s in sets}
    lines = [
        "# Study results",
        "",
        f"Made by `wgps study --trials {args.trials} --part-trials {args.part_trials} --split {args.split} "
        f"--dynamics {args.dynamics}` at commit `{commit}`;"
        f" configs `configs/mdgps_<set>.toml` for the sets {', '.join(sets)}.",
        f"Wall time this invocation: training {seconds['training'] / 60:.0f} min (sets trained earlier "
        f"not counted), total {seconds['total'] / 60:.0f} min.",
        "",
        "## Training (each policy on its own training placements, noise-free)",
        "",
        "| set | grasp success | per object | final eef distance [cm] | samples | training time [min] | code |",
        "|---|---|---|---|---|---|---|",
    ]
    for s, r in results.items():
        f = r["final_policy"]
        per = ", ".join(f"{Path(o).stem} {v['grasp_success']:.0%}" for o, v in f["per_object"].items())
        minutes = r["seconds"]["iterations"] / 60
        lines.append(
            f"| {s} | {f['grasp_success']:.0%} | {per} | {100 * f['final_eef_distance_m']:.2f} | "
            f"{r['samples_used']} | {minutes:.1f} | `{r['code']}` |"
        )
    lines += ["", "## Generalisation", "", (args.out / "success.md").read_text(), "![success](success.png)", ""]
    if robust:
        lines += ["## Robustness", "", f"Policies: {', '.join(robust)} and the planner.", ""]
        lines += [(robust_out / "robustness.md").read_text(), "![robustness](robustness/robustness.png)", ""]
    if args.part_trials > 0:
        lines += [
            "## Unseen parts",
            "",
            f"The generated parts of `{parts}`, {args.part_trials} random placements each.",
            "",
            (parts_out / "success.md").read_text(),
            "",
        ]
    if "primitives" in sets:
        lines += [
            "## Without the descent",
            "",
            "The all-primitives policy and the planner with the grasp routine's descent off (`--grasp.descend false`).",
            "",
            (args.out / "descent_off" / "success.md").read_text(),
            "",
        ]
    if (args.out / "DISCUSSION.md").is_file():
        lines += [
            "## Discussion",
            "",
            "How these results compare with the study's, and why: [DISCUSSION.md](DISCUSSION.md).",
            "",
        ]
    atomic_write(args.out / "README.md", "\n".join(lines))
    print(f"wrote {args.out}/README.md ({seconds['total'] / 60:.0f} min)")
    return 0
