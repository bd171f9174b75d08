"""Compare evaluations trial by trial on the same placements, one pair or several pooled.

    wgps paired BEFORE/trials.csv AFTER/trials.csv [BEFORE AFTER ...] [--before-variant V] [--after-variant V]
                [--pose-error M] [--column NAME]

Two ``wgps evaluate`` runs with the same seed and trial count see the same placements, so each trial
of one pairs with the same trial of the other. This prints, per object, the successes of each, the
95% Wilson intervals over all objects, and an exact two-sided sign test over the discordant pairs
(trials one run grasped and the other did not): the test that uses the pairing.

    wgps paired results/vision_mask/seed1/trials.csv runs/mask/eval_prim_s1_skip/trials.csv

More files pool more pairs: BEFORE AFTER [BEFORE AFTER ...], e.g. one pair per training seed; the
per-object rows and the test then count every pair's trials, and a table gives each pair's own counts.
A file may name its variant as ``PATH#VARIANT`` (over ``--before-variant``/``--after-variant``):

    wgps paired base.csv#base_s0 new.csv#new_s0 base.csv#base_s1 new.csv#new_s1

``--column`` compares a per-trial number instead of success, e.g. ``reach_xy_cm`` (how far the grasp
closed from the true object's): the means of each, the mean paired difference with a 95% interval
(normal approximation) and a sign test over the pairs that differ.

    wgps paired 'ev/trials.csv#s0' 'ev/trials.csv#s0 (image at given pose)' \
        --pose-error 0.03 --column reach_xy_cm
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

from wgps.errors import WgpsError
from wgps.evaluate.reports import wilson

USES_WARP = False


def sign_test(gained: int, lost: int) -> float:
    """Exact two-sided sign test p-value for `gained` against `lost` discordant pairs."""
    n = gained + lost
    if n == 0:
        return 1.0
    k = min(gained, lost)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2**n
    return min(1.0, 2 * tail)


def read_trials(
    path: Path, variant: str, pose_error: str, column: str | None = None
) -> dict[tuple[str, int], bool | float]:
    """{(object, trial): success} of one variant at one pose error ("" is none) in a trials.csv, or
    with ``column`` that column's number (trials where it is empty are left out)."""
    if not path.is_file():
        raise WgpsError(f"no trials file at {path}")
    out = {}
    with path.open() as f:
        rows = csv.DictReader(f)
        if column is not None and column not in (rows.fieldnames or []):
            raise WgpsError(f"{path} has no column {column!r} (it has {', '.join(rows.fieldnames or [])})")
        for row in rows:
            if variant != "*" and row["variant"] != variant:
                continue
            if (row["pose_error_m"] or "0") != (pose_error or "0"):
                continue
            key = (row["object"], int(row["trial"]))
            if column is None:
                out[key] = row["success"] == "True"
            elif row[column] != "":
                out[key] = float(row[column])
    if not out:
        raise WgpsError(f"no trials of variant {variant!r} at pose error {pose_error or 0} in {path}")
    return out


def read_spec(spec: str, default_variant: str, pose_error: str, column: str | None = None) -> dict:
    """:func:`read_trials` of ``PATH`` or ``PATH#VARIANT``."""
    path, _, variant = spec.partition("#")
    return read_trials(Path(path), variant or default_variant, pose_error, column)


def counts(before: dict, after: dict, keys: list) -> tuple[int, int, int, int]:
    """(before's successes, after's, gained, lost) over ``keys``."""
    return (
        sum(before[k] for k in keys),
        sum(after[k] for k in keys),
        sum(after[k] and not before[k] for k in keys),
        sum(before[k] and not after[k] for k in keys),
    )


def differences(before: dict, after: dict, keys: list) -> tuple[float, float, float, float, int, int]:
    """(before's mean, after's, mean of after - before, half-width of its 95% interval, pairs where
    after is larger, pairs where it is smaller) over ``keys``."""
    d = [after[k] - before[k] for k in keys]
    n = len(d)
    mean = sum(d) / n
    sd = math.sqrt(sum((x - mean) ** 2 for x in d) / (n - 1)) if n > 1 else math.nan
    return (
        sum(before[k] for k in keys) / n,
        sum(after[k] for k in keys) / n,
        mean,
        1.96 * sd / math.sqrt(n),
        sum(x > 0 for x in d),
        sum(x < 0 for x in d),
    )


def print_differences(before: dict, after: dict, keys: list, objects: list, per_pair: list, column: str) -> None:
    """The tables of ``--column``: per object, pooled, and per pair."""

    def row(label, ks, stats=None):
        b, c, m, h, up, down = stats or differences(before, after, ks)
        return f"| {label} | {len(ks)} | {b:.2f} | {c:.2f} | {m:+.2f} [{m - h:+.2f}, {m + h:+.2f}] | {up} | {down} |"

    pooled = differences(before, after, keys)

    head = "| {} | trials | before | after | after - before [95%] | larger | smaller |\n" + "|---" * 7 + "|"
    print(f"{column}, trial by trial\n")
    print(head.format("object"))
    for obj in objects:
        print(row(obj, [k for k in keys if k[1] == obj]))
    print(row("**all**", keys, pooled))
    if len(per_pair) > 1:
        print("\n" + head.format("pair"))
        for before_file, after_file, ks in per_pair:
            print(row(f"{before_file} -> {after_file}", ks))
    up, down = pooled[4:]
    print(f"\nsign test over {up + down} pairs that differ: p = {sign_test(up, down):.3g}")


def add_arguments(p) -> None:
    p.add_argument("files", nargs="+", help="BEFORE AFTER [BEFORE AFTER ...]: trials.csv files, each PATH[#VARIANT]")
    p.add_argument("--before-variant", default="*", help="variant name in each BEFORE (* for any)")
    p.add_argument("--after-variant", default="*", help="variant name in each AFTER (* for any)")
    p.add_argument("--pose-error", default="", help="pose error in m as written in the csv (default none)")
    p.add_argument("--column", default=None, help="compare this per-trial number (e.g. reach_xy_cm), not success")


def run(a) -> int:
    if len(a.files) % 2:
        raise WgpsError(f"{len(a.files)} files given; they pair as BEFORE AFTER, so give an even number")

    # Pooled over pairs: the key carries the pair's index, so seed 0's trial 3 never meets seed 1's.
    before, after, keys, per_pair = {}, {}, [], []
    for i in range(0, len(a.files), 2):
        b = read_spec(a.files[i], a.before_variant, a.pose_error, a.column)
        c = read_spec(a.files[i + 1], a.after_variant, a.pose_error, a.column)
        shared = [k for k in c if k in b]  # in the order of AFTER's rows
        if not shared:
            raise WgpsError(f"{a.files[i]} and {a.files[i + 1]} share no (object, trial) pairs")
        pair_keys = [(i, *k) for k in shared]
        before.update({pk: b[k] for pk, k in zip(pair_keys, shared)})
        after.update({pk: c[k] for pk, k in zip(pair_keys, shared)})
        keys += pair_keys
        per_pair.append((a.files[i], a.files[i + 1], pair_keys))
    objects = list(dict.fromkeys(k[1] for k in keys))
    if a.column is not None:
        print_differences(before, after, keys, objects, per_pair, a.column)
        return 0

    print("| object | before | after | gained | lost |")
    print("|---|---|---|---|---|")
    for obj in objects:
        ks = [k for k in keys if k[1] == obj]
        b, c, g, lo = counts(before, after, ks)
        print(f"| {obj} | {b}/{len(ks)} | {c}/{len(ks)} | {g} | {lo} |")
    n = len(keys)
    b, c, g, lo = counts(before, after, keys)
    bl, bh = wilson(b, n)
    cl, ch = wilson(c, n)
    print(
        f"| **all** | {b}/{n} [{100 * bl:.0f}, {100 * bh:.0f}] | {c}/{n} [{100 * cl:.0f}, {100 * ch:.0f}] "
        f"| {g} | {lo} |"
    )
    if len(per_pair) > 1:
        print("\n| pair | before | after | gained | lost | p |")
        print("|---|---|---|---|---|---|")
        for before_file, after_file, ks in per_pair:
            pb, pc, pg, pl = counts(before, after, ks)
            print(
                f"| {before_file} -> {after_file} | {pb}/{len(ks)} | {pc}/{len(ks)} | {pg} | {pl} "
                f"| {sign_test(pg, pl):.3g} |"
            )
    print(f"\nsign test over {g + lo} discordant pairs: p = {sign_test(g, lo):.3g}")
    return 0
