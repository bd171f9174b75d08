"""Training as a library: :func:`run_training` (what ``wgps train`` runs), its run folder and metrics.

:func:`make_algorithm` builds the algorithm ``algorithm.mode`` names (MDGPS with its pre-trained vision
net, or trajectory optimisation alone); :func:`run_training` trains it into a run folder
(:class:`RunFolder`: the config snapshot, the checkpoints, ``metrics.csv``/``.png``, ``result.json``,
MDGPS's ``policy.pt`` and recordings), resuming a checkpoint on request. The options and the run
folder's files are described in :mod:`wgps.cli.train`.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import pickle
import sys
import time
from pathlib import Path

from tqdm import tqdm

from wgps.config import WorldConfig, from_snapshot, to_dict, with_object
from wgps.cores import learner_threads
from wgps.errors import WgpsError
from wgps.files import atomic_output, atomic_write, code_version, fault_point, writable_folder
from wgps.policy.policy import save_policy
from wgps.scene.parts import expand_objects


def _toml(d: dict, prefix: str = "") -> str:
    """Minimal TOML writer for the config snapshot (scalars, lists, nested tables)."""
    lines, tables = [], []
    for k, v in d.items():
        if isinstance(v, dict):
            tables.append((k, v))
        else:
            lines.append(f"{k} = {json.dumps(v)}")
    out = "\n".join(lines) + ("\n" if lines else "")
    for k, v in tables:
        name = f"{prefix}{k}"
        out += f"\n[{name}]\n" + _toml(v, prefix=name + ".")
    return out


def code_segments(rows: list[dict], current: str) -> str:
    """The code versions that ran the iterations, e.g. ``"abc1234 (iterations 0-5), def5678 (6-17)"``.

    Rows from before iterations recorded their code carry none; they count as ``unknown``.
    """
    if not rows:
        return current
    runs: list[list] = []
    for r in rows:
        c = r.get("code") or "unknown"
        if runs and runs[-1][0] == c:
            runs[-1][2] = r["iteration"]
        else:
            runs.append([c, r["iteration"], r["iteration"]])
    if len(runs) == 1:
        return runs[0][0]
    return ", ".join(f"{c} ({'iterations ' if k == 0 else ''}{a}-{b})" for k, (c, a, b) in enumerate(runs))


def plot_metrics(rows: list[dict], path: Path) -> None:
    import matplotlib  # deferred: matplotlib (1 s with pyplot) loads only to draw

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred: as above

    it = [r["iteration"] for r in rows]
    panels = [
        ("mean_cost", "mean sample cost"),
        ("final_eef_distance_m", "final eef distance [m]"),
        ("grasp_success", "grasp success"),
        ("kl", "KL of the C-step"),
        ("step_mult", "step multiplier"),
        ("t_total", "wall time per iteration [s]"),
    ]
    if "sstep_loss" in rows[0]:
        panels.insert(5, ("sstep_loss", "S-step loss (end of each S-step)"))
    fig, axes = plt.subplots(2, (len(panels) + 1) // 2, figsize=(4 * ((len(panels) + 1) // 2), 6))
    for ax, (key, title) in zip(axes.flat, panels):
        ax.plot(it, [r.get(key, float("nan")) for r in rows], "o-")
        ax.set_title(title)
        ax.set_xlabel("iteration")
        ax.grid(True, alpha=0.3)
    axes[0, 1].axhline(0.01, color="r", ls="--", lw=1)
    axes[0, 1].set_yscale("log")
    if "sstep_loss" in rows[0]:
        axes.flat[5].set_yscale("log")
    for ax in axes.flat[len(panels) :]:
        ax.axis("off")
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


class RunFolder:
    """A training run's folder: its config snapshot, its checkpoints (the last two) and the files
    derived from them.

    Each iteration's checkpoint is written first, atomically; ``metrics.csv`` and ``metrics.png``
    are derived from it and rewritten afterwards (a failure there is a warning, never a lost
    iteration). The config snapshot is written when the run starts; a folder whose run never
    completed an iteration holds nothing to protect and takes any config.
    """

    def __init__(self, out: Path):
        self.out = Path(out)
        self.checkpoint = self.out / "checkpoint.pkl"
        self.previous = self.out / "checkpoint.prev.pkl"

    def start(self, cfg_dict: dict, resume: bool) -> dict | None:
        """Check the folder for this config; the checkpoint to resume from (or None for a fresh start)."""
        out = writable_folder(self.out, "--out")
        if not self.checkpoint.exists():
            if resume:
                raise WgpsError(f"nothing to resume in {out}: it holds no checkpoint.pkl (start without --resume)")
            self._write_snapshot(cfg_dict)
            return None
        snapshot = out / "config.json"
        if not snapshot.is_file():
            raise WgpsError(f"{out} holds a checkpoint.pkl but no config.json: not a run folder, use another --out")
        try:
            old = to_dict(from_snapshot(WorldConfig, json.loads(snapshot.read_text()), f"the run in {out}"))
        except (OSError, ValueError):
            old = None
        if old is None or _without_iterations(old) != _without_iterations(cfg_dict):
            raise WgpsError(
                f"{out} holds a run of another config: use another --out, or the same config to --resume "
                "(only algorithm.iterations may change)"
            )
        if not resume:
            raise WgpsError(f"{out} already holds a run: pass --resume to continue it, or choose another --out")
        ckpt = self._read_checkpoint()
        done = ckpt["iteration"] + 1
        wanted = cfg_dict["algorithm"]["iterations"] + cfg_dict["refine"]["iterations"]
        if wanted < done:
            raise WgpsError(
                f"{out} has completed {done} iterations: --algorithm.iterations (plus --refine.iterations) must be "
                f"at least {done} to resume it"
            )
        if old != cfg_dict:  # a longer (or shorter, still reached) run of the same training
            self._write_snapshot(cfg_dict)
        return ckpt

    def _write_snapshot(self, cfg_dict: dict) -> None:
        atomic_write(self.out / "config.json", json.dumps(cfg_dict, indent=1))
        atomic_write(self.out / "config.toml", _toml(cfg_dict))

    def _read_checkpoint(self) -> dict:
        try:
            with open(self.checkpoint, "rb") as f:
                ckpt = pickle.load(f)
            if not {"iteration", "rows", "algorithm"} <= set(ckpt):
                raise ValueError("keys missing")
            return ckpt
        except Exception as exc:  # noqa: BLE001 -- a damaged file fails in many ways; all mean the same
            way_out = "start afresh with another --out"
            if self.previous.exists():
                way_out = (
                    f"the one before it is kept: `mv {self.previous} {self.checkpoint}` and --resume again "
                    f"(it repeats the last iteration), or {way_out}"
                )
            raise WgpsError(f"{self.checkpoint} is damaged ({type(exc).__name__}); {way_out}") from None

    def save(self, itr: int, rows: list[dict], algorithm_state: dict, code: str) -> None:
        """The checkpoint of iteration ``itr`` (the previous one kept), then the files derived from it."""
        data = pickle.dumps({"iteration": itr, "rows": rows, "algorithm": algorithm_state, "code": code})
        atomic_write(self.checkpoint, data, previous=self.previous)
        self.write_derived(rows)

    def write_derived(self, rows: list[dict]) -> None:
        """metrics.csv and metrics.png from the rows; a failure is a warning (the checkpoint holds the rows)."""
        try:
            buf = io.StringIO()
            # Every row's columns: rows saved by an older version may hold one this version dropped.
            w = csv.DictWriter(buf, fieldnames=list(dict.fromkeys(k for row in rows for k in row)), restval="")
            w.writeheader()
            w.writerows(rows)
            atomic_write(self.out / "metrics.csv", buf.getvalue())
            fault_point("plot")
            plot_metrics(rows, self.out / "metrics.png")
        except Exception as exc:  # noqa: BLE001 -- derived files must never cost the iteration
            print(
                f"warning: could not write the metrics files in {self.out}: {type(exc).__name__}: {exc}",
                file=sys.stderr,
            )


def _without_iterations(cfg_dict: dict) -> dict:
    """The config without ``algorithm.iterations`` and ``refine.iterations``: they only say where the run
    stops, so a resumed run may extend it (the iterations before are the same either way)."""
    drop = lambda section: {k: v for k, v in cfg_dict[section].items() if k != "iterations"}  # noqa: E731
    return {**cfg_dict, "algorithm": drop("algorithm"), "refine": drop("refine")}


def make_algorithm(cfg: WorldConfig, progress: bool = True, pool=None):
    """The algorithm ``cfg.algorithm.mode`` names, with what it needs built (MDGPS: the pre-trained
    vision net), its jobs run on ``pool`` (default: in this process); returns (algorithm, setup
    seconds per phase)."""
    setup_seconds: dict = {}
    t0 = time.perf_counter()
    if cfg.algorithm.mode == "mdgps":
        # deferred: torch and the vision net load only for MDGPS
        import torch

        # deferred: as above
        from wgps.mdgps import MDGPSAlgorithm
        from wgps.policy.vision import pretrained_vision

        torch.set_num_threads(learner_threads())
        vision, vision_metrics, setup_seconds = pretrained_vision(cfg, progress=progress)
        print(
            f"vision net: held-out error gripper {vision_metrics['test_gripper_error_cm']:.2f} cm, "
            f"object {vision_metrics['test_object_error_cm']:.2f} cm"
        )
        algo = MDGPSAlgorithm(cfg, vision=vision, progress=progress, pool=pool)
    else:
        # deferred: the algorithm (Warp, Newton) loads when a run starts, not with RunFolder or code_segments
        from wgps.algorithm import TrajOptAlgorithm

        algo = TrajOptAlgorithm(cfg, progress=progress, pool=pool)
    setup_seconds["setup_total"] = time.perf_counter() - t0
    return algo, setup_seconds


def check_training_task(cfg: WorldConfig) -> None:
    """Every training object at every placement it can be given (:func:`wgps.scene.feasibility.check_task`):
    the conditions, or with placements drawn afresh the ``placement_spread`` square at any yaw."""
    from wgps.scene.feasibility import check_task  # deferred: pxr loads with the run

    a = cfg.algorithm
    random = a.placements == "random"
    where = "algorithm.placement_spread" if random else "scene.conditions"
    for name in expand_objects(a.objects) or [cfg.scene.object]:
        ocfg = with_object(cfg, name) if name else cfg
        check_task(ocfg, spread=a.placement_spread if random else None, what=f"{name or 'the stage object'} ({where})")


def run_training(
    cfg: WorldConfig,
    out: Path,
    resume: bool = False,
    name: str = "run",
    config_path: str = "",
    stop_after: int | None = None,
    workers: int = 1,
    ray_address: str = "",
    log_to_driver: bool = True,
) -> dict | None:
    """Train ``cfg`` into the run folder ``out`` (resuming its checkpoint if ``resume``), sampling,
    grasping and linearising on ``workers`` workers (:class:`wgps.workers.Pool`, ``log_to_driver``: its
    actors' output on this console); the result (also written to ``out/result.json``), or None when
    stopped early by ``stop_after`` iterations."""
    # deferred: as for the algorithm
    from wgps.workers import Pool

    check_training_task(cfg)  # a wrong name or a task the arm cannot do fails before the folder and the net
    cfg_dict = to_dict(cfg)
    folder = RunFolder(out)
    checkpoint = folder.start(cfg_dict, resume)
    code = code_version()  # of this process: a resumed run may span several
    pool = Pool(cfg, workers, ray_address, log_to_driver=log_to_driver)
    try:
        return _train(cfg, cfg_dict, out, folder, checkpoint, code, pool, name, config_path, stop_after)
    finally:
        pool.close()


def _train(cfg, cfg_dict, out, folder, checkpoint, code, pool, name, config_path, stop_after) -> dict | None:

    # deferred: pxr loads with the run (the stage camera of policy.pt)
    from wgps.scene.stage import load_task

    algo, setup_seconds = make_algorithm(cfg, pool=pool)
    rows, start = [], 0
    if checkpoint is not None:
        algo.load_state_dict(checkpoint["algorithm"])
        rows, start = checkpoint["rows"], checkpoint["iteration"] + 1
        folder.write_derived(rows)  # a kill may have cut them short after the checkpoint
        print(f"resuming {out} after iteration {checkpoint['iteration']}")
    a = cfg.algorithm
    total = a.iterations + cfg.refine.iterations  # refinement iterations follow MDGPS's
    bar = tqdm(range(start, total), desc=f"{name} ({cfg.dynamics.kind})", unit="itr", initial=start, total=total)
    for itr in bar:
        stats = algo.iteration(itr) if itr < a.iterations else algo.refine_iteration(itr)
        rows.append({**dataclasses.asdict(stats), "code": code})
        folder.save(itr, rows, algo.state_dict(), code)
        bar.set_postfix(
            cost=f"{stats.mean_cost:.1f}",
            dist=f"{100 * stats.final_eef_distance_m:.2f}cm",
            grasp=f"{stats.grasp_success:.0%}",
        )
        if stop_after is not None and itr + 1 >= stop_after:
            print(f"stopped after iteration {itr} (--stop-after)")
            return None

    code = code_segments(rows, code)
    result = {
        "config": config_path,
        "dynamics": cfg.dynamics.kind,
        "iterations": a.iterations,
        "samples_used": algo.samples_used,
    }
    t0 = time.perf_counter()
    if a.mode == "mdgps":
        camera = load_task(cfg.scene).camera
        save_policy(out / "policy.pt", algo.trained_policy(), cfg_dict, code, camera.view() if camera else None)
        final = algo.evaluate(recording_dir=out / "recordings")
        phases = ("t_sample", "t_grasp", "t_dynamics", "t_policy_fit", "t_trajopt", "t_sstep")
        result |= {
            "final_policy": final,
            "refine_iterations": cfg.refine.iterations,
            "sstep_loss_last": rows[a.iterations - 1]["sstep_loss"],
            "code": code,
            "seconds": {
                **setup_seconds,
                **{p[2:]: float(sum(r.get(p, 0.0) for r in rows)) for p in phases},
                "iterations": float(sum(r["t_total"] for r in rows)),
                "evaluation": time.perf_counter() - t0,
            },
        }
        per = ", ".join(
            f"{Path(n).stem} {v['grasp_success']:.0%} ({100 * v['final_eef_distance_m']:.1f} cm)"
            for n, v in final["per_object"].items()
        )
        where = (
            "on the training placements"
            if a.placements == "fixed"
            else f"at {final['rollouts']} placements drawn afresh within the training spread"
        )
        summary = f"trained policy, noise-free {where}: grasp success {final['grasp_success']:.0%} [{per}]"
    else:
        final, final_mean = algo.evaluate(noisy=True), algo.evaluate()
        result |= {
            "final_rollouts": final,
            "final_noise_free": final_mean,
            "train_seconds": float(sum(r["t_total"] for r in rows)),
            "eval_seconds": time.perf_counter() - t0,
            "code": code,
        }
        summary = (
            f"final controllers ({final['rollouts']} rollouts): "
            f"eef distance {100 * final['final_eef_distance_m']:.2f} cm, grasp success {final['grasp_success']:.0%}; "
            f"noise-free: {100 * final_mean['final_eef_distance_m']:.2f} cm, {final_mean['grasp_success']:.0%}"
        )
    atomic_write(out / "result.json", json.dumps(result, indent=1))
    print(f"{summary}. Run folder: {out}")
    return result


if __name__ == "__main__":  # python -m wgps.train: the same as wgps train
    from wgps.cli import alias

    alias("train")
