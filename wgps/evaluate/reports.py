"""Reports of an evaluation: 95% Wilson intervals, the success table and heat map, robustness against pose error."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from wgps.evaluate.cache import BLANKED, GIVEN_POSE, image_control
from wgps.files import atomic_output, atomic_write


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a success rate."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def newcombe(k1: int, n1: int, k2: int, n2: int) -> tuple[float, float, float]:
    """The difference of two independent success rates k1/n1 - k2/n2 and its 95% interval (Newcombe's hybrid
    score interval, from the two Wilson intervals)."""
    p1, p2 = k1 / n1, k2 / n2
    (l1, u1), (l2, u2) = wilson(k1, n1), wilson(k2, n2)
    d = p1 - p2
    return d, d - math.sqrt((p1 - l1) ** 2 + (u2 - p2) ** 2), d + math.sqrt((u1 - p1) ** 2 + (p2 - l2) ** 2)


def write_success_table(rows: list[dict], out: Path) -> str:
    """success.csv, success.md and success.png from rows {policy, object, successes, trials, note}."""
    with atomic_output(out / "success.csv") as tmp, open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["policy", "object", "successes", "trials", "success_rate", "ci95_low", "ci95_high", "note"])
        for r in rows:
            lo, hi = wilson(r["successes"], r["trials"])
            rate = r["successes"] / r["trials"] if r["trials"] else float("nan")
            w.writerow(
                [
                    r["policy"],
                    r["object"],
                    r["successes"],
                    r["trials"],
                    f"{rate:.3f}",
                    f"{lo:.3f}",
                    f"{hi:.3f}",
                    r["note"],
                ]
            )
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
    atomic_write(out / "success.md", "Grasp success (95% Wilson interval, successes/trials)\n\n" + table + "\n")
    _heatmap(grid, policies, objects, out / "success.png")
    return table


def _heatmap(grid: np.ndarray, policies: list[str], objects: list[str], path: Path) -> None:
    import matplotlib  # deferred: matplotlib (1 s with pyplot) loads only to draw

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred: as above

    # Cells about 1.1 x 0.45 inch: the canvas follows the table, not a fixed figure size.
    fig, ax = plt.subplots(figsize=(1.1 * len(objects) + 3.0, 0.45 * len(policies) + 1.4))
    cmap = plt.get_cmap("viridis")
    im = ax.imshow(np.nan_to_num(grid, nan=0.0), vmin=0.0, vmax=1.0, cmap=cmap, aspect="auto")
    ax.set_xticks(range(len(objects)), objects, rotation=30, ha="right")
    ax.set_yticks(range(len(policies)), policies)
    for i in range(len(policies)):
        for j in range(len(objects)):
            v = grid[i, j]
            r, g, b, _ = cmap(0.0 if np.isnan(v) else v)
            # Dark text on the bright end of the map (yellow), white on the dark end.
            colour = "black" if 0.299 * r + 0.587 * g + 0.114 * b > 0.5 else "white"
            ax.text(j, i, "n/a" if np.isnan(v) else f"{v:.0%}", ha="center", va="center", color=colour)
    fig.colorbar(im, ax=ax, label="grasp success", fraction=0.04, pad=0.02)
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)


def write_robustness(rows: list[dict], out: Path) -> str:
    """robustness.csv/.md/.png (a panel per object) from rows {object, variant, offset_m, successes, trials}."""
    import matplotlib  # deferred: matplotlib (1 s with pyplot) loads only to draw

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred: as above

    with atomic_output(out / "robustness.csv") as tmp, open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["object", "variant", "offset_m", "successes", "trials", "success_rate", "ci95_low", "ci95_high"])
        for r in rows:
            lo, hi = wilson(r["successes"], r["trials"])
            w.writerow(
                [
                    r["object"],
                    r["variant"],
                    r["offset_m"],
                    r["successes"],
                    r["trials"],
                    f"{r['successes'] / max(1, r['trials']):.3f}",
                    f"{lo:.3f}",
                    f"{hi:.3f}",
                ]
            )
    objects = list(dict.fromkeys(r["object"] for r in rows))
    offsets = sorted({r["offset_m"] for r in rows})
    lines = [
        "| object | variant | " + " | ".join(f"{100 * o:.0f} cm" for o in offsets) + " |",
        "|---" * (len(offsets) + 2) + "|",
    ]
    fig, axes = plt.subplots(1, len(objects), figsize=(6 * len(objects), 4), squeeze=False)
    # A colour per policy, a line style per image control: a policy and its controls read as one family.
    styles = {"": "o-", GIVEN_POSE: "s--", BLANKED: "x:"}

    def family(variant: str) -> tuple[str, str]:
        control = image_control(variant)
        return variant.removesuffix(" " + control) if control else variant, control

    colours = {f: f"C{i % 10}" for i, f in enumerate(dict.fromkeys(family(r["variant"])[0] for r in rows))}
    for obj, ax in zip(objects, axes[0]):
        mine = [r for r in rows if r["object"] == obj]
        for v in dict.fromkeys(r["variant"] for r in mine):
            vr = sorted((r for r in mine if r["variant"] == v), key=lambda r: r["offset_m"])
            rate = [r["successes"] / max(1, r["trials"]) for r in vr]
            ci = np.array([wilson(r["successes"], r["trials"]) for r in vr])
            x = [100 * r["offset_m"] for r in vr]
            name, control = family(v)
            ax.plot(x, rate, styles[control], color=colours[name], label=v)
            ax.fill_between(x, ci[:, 0], ci[:, 1], color=colours[name], alpha=0.06 if control else 0.15)
            cells = " | ".join(f"{r['successes']}/{r['trials']} ({rt:.0%})" for r, rt in zip(vr, rate))
            lines.append(f"| {obj} | {v} | {cells} |")
        ax.set_title(obj)
        ax.set_xlabel("error of the given object position [cm]")
        ax.set_ylabel("grasp success")
        ax.set_ylim(-0.05, 1.05)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_output(out / "robustness.png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    table = "\n".join(lines)
    atomic_write(
        out / "robustness.md",
        "Grasp success against the error of the given object pose (successes/trials)\n\n" + table + "\n",
    )
    return table


#: Failure reasons in the order the tables list them (see :class:`wgps.world.GraspOutcome`).
REASONS = ("held", "missed", "pushed away", "slipped", "dropped on return", "moved in hand")
#: Per-trial diagnostics averaged in the tables: (key, column title).
DIAGNOSTICS = (
    ("final_eef_cm", "final eef error [cm]"),
    ("reach_xy_cm", "xy off grasp [cm]"),
    ("reach_closing_cm", "of it along the closing [cm]"),
    ("reach_lateral_cm", "of it square to the closing [cm]"),
    ("reach_z_cm", "z above grasp [cm]"),
    ("lift_cm", "lift [cm]"),
    ("posture_offset_cm", "off the requested posture [cm]"),
)


def write_diagnostics(rows: list[dict], robust: list[dict], out: Path) -> str:
    """trials.csv (every trial of every cell) and diagnostics.md (per cell: the failure reasons and the
    mean diagnostics) from the success and robustness rows' ``per_trial`` lists; returns the table."""
    cells = [(r["policy"], r["object"], None, r.get("per_trial") or []) for r in rows]
    cells += [(r["variant"], r["object"], r["offset_m"], r["per_trial"]) for r in robust]
    keys = ["success", "reason"] + [k for k, _ in DIAGNOSTICS] + ["pushed_cm", "slip_mm", "between_pads"]
    with atomic_output(out / "trials.csv") as tmp, open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["variant", "object", "pose_error_m", "trial", *keys])
        for variant, obj, offset, trials in cells:
            for i, t in enumerate(trials):
                w.writerow([variant, obj, "" if offset is None else offset, i, *(t[k] for k in keys)])
    head = ["variant", "object", "pose error", *REASONS, *(title for _, title in DIAGNOSTICS)]
    lines = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    for variant, obj, offset, trials in cells:
        if not trials:
            continue
        counts = [sum(t["reason"] == reason for t in trials) for reason in REASONS]
        means = [f"{np.mean([t[k] for t in trials]):.1f}" for k, _ in DIAGNOSTICS]
        where = "" if offset is None else f"{100 * offset:.0f} cm"
        lines.append(f"| {variant} | {obj} | {where} | " + " | ".join(map(str, counts + means)) + " |")
    table = "\n".join(lines)
    atomic_write(
        out / "diagnostics.md",
        "Why trials failed, per cell (counts of each outcome), and the mean final eef error, offset of the grasp\n"
        "centre from the true object's grasp at the episode's end (horizontal, its parts along the fingers'\n"
        "closing direction and square to it, and height), object lift, and the object's offset in the hand at\n"
        "the end from where the requested grasping posture puts it. Every trial: trials.csv.\n\n" + table + "\n",
    )
    return table
