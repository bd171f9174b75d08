"""Compare two evaluations trial by trial on the same placements.

Two `wgps.evaluate` runs with the same seed and trial count see the same placements, so each trial
of one pairs with the same trial of the other. This prints, per object, the successes of each, the
95% Wilson intervals over all objects, and an exact two-sided sign test over the discordant pairs
(trials one run grasped and the other did not): the test that uses the pairing.

    python tools/paired_trials.py results/vision_mask/seed1/trials.csv runs/mask/eval_prim_s1_skip/trials.csv
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

from wgps.evaluate.reports import wilson


def sign_test(gained: int, lost: int) -> float:
    """Exact two-sided sign test p-value for `gained` against `lost` discordant pairs."""
    n = gained + lost
    if n == 0:
        return 1.0
    k = min(gained, lost)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2**n
    return min(1.0, 2 * tail)


def read_trials(path: Path, variant: str, pose_error: str) -> dict[tuple[str, int], bool]:
    """{(object, trial): success} of one variant at one pose error ("" is none) in a trials.csv."""
    if not path.is_file():
        sys.exit(f"error: no trials file at {path}")
    out = {}
    with path.open() as f:
        for row in csv.DictReader(f):
            if variant != "*" and row["variant"] != variant:
                continue
            if (row["pose_error_m"] or "0") != (pose_error or "0"):
                continue
            out[(row["object"], int(row["trial"]))] = row["success"] == "True"
    if not out:
        sys.exit(f"error: no trials of variant {variant!r} at pose error {pose_error or 0} in {path}")
    return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("before", type=Path, help="trials.csv of the reference evaluation")
    p.add_argument("after", type=Path, help="trials.csv of the evaluation to compare")
    p.add_argument("--before-variant", default="*", help="variant name in BEFORE (* for any)")
    p.add_argument("--after-variant", default="*", help="variant name in AFTER (* for any)")
    p.add_argument("--pose-error", default="", help="pose error in m as written in the csv (default none)")
    a = p.parse_args(argv)

    before = read_trials(a.before, a.before_variant, a.pose_error)
    after = read_trials(a.after, a.after_variant, a.pose_error)
    keys = [k for k in after if k in before]  # in the order of AFTER's rows
    if not keys:
        sys.exit("error: the two evaluations share no (object, trial) pairs")
    objects = list(dict.fromkeys(k[0] for k in keys))

    print("| object | before | after | gained | lost |")
    print("|---|---|---|---|---|")
    totals = [0, 0, 0, 0]
    for obj in objects:
        ks = [k for k in keys if k[0] == obj]
        b = sum(before[k] for k in ks)
        c = sum(after[k] for k in ks)
        g = sum(after[k] and not before[k] for k in ks)
        lo = sum(before[k] and not after[k] for k in ks)
        print(f"| {obj} | {b}/{len(ks)} | {c}/{len(ks)} | {g} | {lo} |")
        for i, v in enumerate((b, c, g, lo)):
            totals[i] += v
    n = len(keys)
    b, c, g, lo = totals
    bl, bh = wilson(b, n)
    cl, ch = wilson(c, n)
    print(
        f"| **all** | {b}/{n} [{100 * bl:.0f}, {100 * bh:.0f}] | {c}/{n} [{100 * cl:.0f}, {100 * ch:.0f}] "
        f"| {g} | {lo} |"
    )
    print(f"\nsign test over {g + lo} discordant pairs: p = {sign_test(g, lo):.3g}")


if __name__ == "__main__":
    main()
