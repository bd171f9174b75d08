"""What the evaluating commands' options mean: the ``--objects`` list, the names objects and policies
take in tables and file names, and the pose errors ``--pose-error`` draws.

Shared by ``wgps evaluate``, ``wgps demo``, ``wgps grasp-table`` and ``wgps reach-profile``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from wgps.config import resolve_path
from wgps.errors import WgpsError
from wgps.scene.objects import catalogue
from wgps.scene.parts import part_info, split_objects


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
    # deferred: wgps.recording loads Warp and pxr; the other options need neither
    from wgps.recording import recording_path

    return unique_name(recording_path(Path("."), spec).stem, used)


def object_label(spec: str) -> dict:
    """A table's columns for ``spec`` before any grasp: ``object`` (its label: a catalogue name, or a path's
    stem) and, for a generated part (from its set's manifest), ``family``, ``size_mm`` and ``mass_g``; else ""."""

    if spec in catalogue():
        label, info = spec, None
    else:
        label, info = Path(spec).stem, part_info(resolve_path(spec))
    row = {"object": label, "family": "", "size_mm": "", "mass_g": ""}
    if info:
        row["family"] = info.get("family", "")
        size = info.get("size") or []
        row["size_mm"] = " x ".join(f"{1000 * float(e):.0f}" for e in size)
        row["mass_g"] = f"{1000 * float(info.get('mass', math.nan)):.0f}"
    return row


def object_list(text: str) -> list[str]:
    """The ``--objects`` list: its comma-separated entries, each once, part sets expanded to their parts' USD files."""

    objects = list(dict.fromkeys(split_objects(text)))
    if not objects:
        raise WgpsError(
            "--objects names no object: give catalogue names, mesh paths or part sets (parts-test, "
            "parts-primitives:box, ...), comma-separated"
        )
    return objects


def among_objects(text: str, objects: list[str]) -> list[str]:
    """The ``--robust-objects`` list, each entry as ``objects`` spells it: a file path matches the entry of
    ``objects`` naming the same file (``scenes/parts/dev/dev_nut_0.usda`` the part ``parts-dev`` expanded to).
    An entry ``objects`` lacks is one line naming it."""

    def same(a: str, b: str) -> bool:
        return a == b or (bool(Path(a).suffix) and bool(Path(b).suffix) and Path(a).resolve() == Path(b).resolve())

    wanted = object_list(text)
    stray = [w for w in wanted if not any(same(w, o) for o in objects)]
    if stray:
        raise WgpsError(f"--robust-objects {', '.join(map(repr, stray))}: not among --objects")
    return [next(o for o in objects if same(w, o)) for w in wanted]


def policy_labels(runs: list[Path]) -> list[str]:
    """The table names of ``--policy`` runs, in order: a run folder's name, and a file's stem, except a run's
    own ``policy.pt``, which takes its folder's name (``seed0/policy.pt`` and ``seed1/policy.pt`` are two
    policies, not one named twice); a name already taken gets ``_2``, ``_3``..."""
    used: set[str] = set()
    out = []
    for run in map(Path, runs):
        name = run.name if run.is_dir() else run.stem
        if run.name == "policy.pt" and run.parent.name not in ("", ".", ".."):
            name = run.parent.name
        out.append(unique_name(name, used))
    return out


def pose_errors(trials: int, offset: float, rng: np.random.Generator) -> np.ndarray:
    """[trials, 3] position errors of length ``offset`` [m] on the table, in directions evenly spaced from a
    random start and shuffled over the trials. Independent directions leaned one way: seed 0's 20 at 3 cm
    had a mean |x| of 2.5 cm against |y| 1.3 cm, and whether a grasp takes up an offset depends on its
    direction (along the closing, or square to it; results/given_pose)."""
    angle = rng.uniform(0.0, 2 * np.pi) + rng.permutation(trials) * (2 * np.pi / trials)
    return offset * np.stack([np.cos(angle), np.sin(angle), np.zeros(trials)], axis=1)
