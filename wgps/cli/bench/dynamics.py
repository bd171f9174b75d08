"""Benchmark the dynamics: time of a T-step linearisation per mode, and the Jacobians' errors.

    wgps bench dynamics [--horizon 100] [--json] [--backward-profile] [--smoke] [--section.key VALUE ...]

Linearises one sampled trajectory (random torques around gravity compensation, free space) with
the batched tape (T - 1 worlds, 14 backward passes + 18 kinematic ones; with ``sim.graph_capture`` the
14 replayed from one captured graph, timed against plain ones in the same run, with the memory the
capture holds), batched one-sided finite differences (22 (T - 1) worlds, one forward pass), the
unbatched tape (one world per time step, timed on a few steps and scaled to T - 1), and times the
fitted model on 20 trajectories.
Errors are normalised max |J - J_central| / max |J_central| against central differences of the
same step (eps 3e-3), over the q, qdot and u columns, on the steps clear of joint limits.

``--backward-profile`` adds where a tape linearisation's time goes: one forward and one backward pass
at T - 1 worlds and at 14 (T - 1) (the 14 rows as more worlds, seeded in one pass), and the kernels of
one backward pass with their share of its time.

``--smoke``: a 6-step horizon, every time and error checked finite.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from wgps.config import WorldConfig, load_config

SHARED = {"config": None, "smoke": False}
OVERRIDES = True

COLS = list(range(14)) + list(range(32, 39))


def timed(fn, repeats: int = 2) -> tuple[float, object]:
    fn()  # warm-up (kernel loads, allocations)
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def _rss_mb() -> float | None:
    """This process's resident memory [MB] (Linux; None elsewhere)."""
    status = Path("/proc/self/status")
    if not status.is_file():
        return None
    return int(status.read_text().split("VmRSS:")[1].split()[0]) / 1024


def backward_profile(world, x: np.ndarray, u: np.ndarray, cond: np.ndarray, log) -> dict:
    """Pass times at T - 1 and 14 (T - 1) worlds, and the kernels of one backward pass [s]."""

    # deferred: the simulator (Warp) loads only when the benchmark runs, not for --help
    import warp._src.tape as warp_tape

    # deferred: as above
    from wgps.dynamics.analytic import StepLinearizer

    res, linearizers = {}, {}
    for rows_as_worlds in (1, 14):
        xr, ur = np.repeat(x, rows_as_worlds, axis=0), np.repeat(u, rows_as_worlds, axis=0)
        lin = linearizers[rows_as_worlds] = StepLinearizer(world, len(xr), "tape")
        lin.linearize(xr, ur, cond)
        lin.linearize(xr, ur, cond)  # captures the backward pass
        lin._place(xr[:, :7], xr[:, 7:14], cond, lin.states[0])
        t_forward, tape = timed(lambda lin=lin, ur=ur: lin._forward_tape(ur), repeats=1)
        backward = lin._backward_passes(tape)
        t_backward, _ = timed(lambda backward=backward: backward(1), repeats=1)
        res[f"pass_{len(xr)}_worlds_s"] = {"forward": t_forward, "backward": t_backward}
        print(
            f"one tape pass at {len(xr)} worlds: forward {t_forward * 1e3:.0f} ms, backward {t_backward * 1e3:.0f} ms",
            file=log,
            flush=True,
        )
    (f1, b1), (f14, b14) = ((v["forward"], v["backward"]) for v in res.values())
    res["rows_apart_s"], res["rows_as_worlds_s"] = f1 + 14 * b1, f14 + b14
    print(
        f"14 rows: apart (1 forward + 14 backward) {res['rows_apart_s']:.2f} s, as worlds (1 + 1 at 14x the "
        f"worlds) {res['rows_as_worlds_s']:.2f} s",
        file=log,
        flush=True,
    )
    # The kernels of one plain backward pass at T - 1 worlds: time each adjoint launch the tape makes
    # (``warp_tape.wp`` is the warp module: its ``launch`` is swapped for the pass, then restored).
    lin = linearizers[1]
    lin._place(x[:, :7], x[:, 7:14], cond, lin.states[0])
    tape = lin._forward_tape(u)
    tape.backward(grads={lin.x_next: lin._seeds[0]})  # so the tape knows the gradient buffers it zeroes
    launch, per_kernel = warp_tape.wp.launch, collections.Counter()

    def timed_launch(*args, **kwargs):
        t0 = time.perf_counter()
        launch(*args, **kwargs)
        per_kernel[kwargs["kernel"].key] += time.perf_counter() - t0

    warp_tape.wp.launch = timed_launch
    try:
        tape.zero()
        t0 = time.perf_counter()
        tape.backward(grads={lin.x_next: lin._seeds[1]})
        total = time.perf_counter() - t0
    finally:
        warp_tape.wp.launch = launch
    res["backward_kernels_share"] = {k: v / total for k, v in per_kernel.most_common(6)}
    for k, share in res["backward_kernels_share"].items():
        print(f"  {share:5.1%} of a backward pass: {k}", file=log)
    return res


def err(J: np.ndarray, ref: np.ndarray) -> float:
    return float(np.abs(J[:, :, COLS] - ref[:, :, COLS]).max() / np.abs(ref[:, :, COLS]).max())


def add_arguments(p) -> None:
    p.add_argument("--horizon", type=int, default=100)
    p.add_argument("--unbatched-steps", type=int, default=3, help="time steps timed for the unbatched tape")
    p.add_argument("--json", action="store_true")
    p.add_argument("--backward-profile", action="store_true", help="pass times by world count, backward kernels")


def run(args) -> int:
    # deferred: the simulator (Warp) loads only when the benchmark runs, not for --help
    from wgps.controller import LinearGaussianController

    # deferred: as above
    from wgps.dynamics.analytic import StepLinearizer
    from wgps.dynamics.fitted import FittedDynamics
    from wgps.sampling import sample
    from wgps.world import DX, World

    cfg = load_config(WorldConfig, args.config, args.overrides)
    T = 6 if args.smoke else args.horizon
    log = sys.stderr if args.json else sys.stdout
    ctrl = LinearGaussianController(np.zeros((T, 7, DX)), np.zeros((T, 7)), np.tile(4.0 * np.eye(7), (T, 1, 1)))
    world = World(cfg, num_worlds=20)
    samples = sample(world, ctrl, np.zeros((20, 3)), np.zeros(20, dtype=int), np.random.default_rng(cfg.seed))
    x, u, cond = samples.x[0, :-1], samples.u[0, :-1], np.zeros(3)
    res = {"horizon": T, "substeps": cfg.sim.substeps, "device": cfg.sim.device}

    tape = StepLinearizer(world, T - 1, "tape")
    tape.linearize(x, u, cond)  # plain: loads the kernels
    rss_before = _rss_mb()
    res["tape_batched_s"], (_, J_tape) = timed(lambda: tape.linearize(x, u, cond))  # captures, replays
    res["tape_capture_rss_mb"] = _rss_mb() - rss_before if rss_before is not None else None
    plain_cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, graph_capture=False))
    plain = StepLinearizer(World(plain_cfg, num_worlds=1, task=world.task), T - 1, "tape")
    res["tape_batched_plain_s"], (_, J_plain) = timed(lambda: plain.linearize(x, u, cond))
    res["tape_capture_speedup"] = res["tape_batched_plain_s"] / res["tape_batched_s"]
    res["tape_capture_same_numbers"] = bool(np.array_equal(J_tape, J_plain))
    print(
        f"tape, batched ({T - 1} worlds):        {res['tape_batched_s']:.3f} s (capture "
        f"{'on' if cfg.sim.graph_capture else 'off'}; plain backward passes {res['tape_batched_plain_s']:.3f} s, "
        f"x{res['tape_capture_speedup']:.2f}, same numbers: {res['tape_capture_same_numbers']}; the capture "
        f"added {res['tape_capture_rss_mb'] or 0:.0f} MB)",
        file=log,
        flush=True,
    )
    if args.backward_profile:
        res["backward_profile"] = backward_profile(world, x, u, cond, log)
    fd = StepLinearizer(world, T - 1, "fd", fd_eps=1e-3)
    res["fd_batched_s"], (_, J_fd) = timed(lambda: fd.linearize(x, u, cond))
    print(f"fd one-sided, batched ({22 * (T - 1)} worlds): {res['fd_batched_s']:.3f} s", file=log, flush=True)
    k = 1 if args.smoke else args.unbatched_steps
    single = StepLinearizer(world, 1, "tape")
    t_single, _ = timed(lambda: [single.linearize(x[t : t + 1], u[t : t + 1], cond) for t in range(k)], repeats=1)
    res["tape_unbatched_s"] = t_single / k * (T - 1)
    print(
        f"tape, unbatched (1 world x {T - 1}):     {res['tape_unbatched_s']:.3f} s (timed on {k} steps)",
        file=log,
        flush=True,
    )
    fitted = FittedDynamics()
    t0 = time.perf_counter()
    fitted.fit(samples)
    res["fitted_20_s"] = time.perf_counter() - t0
    print(f"fitted (GMM prior, 20 trajectories):  {res['fitted_20_s']:.3f} s", file=log, flush=True)

    eps = 3e-3
    _, Jp = StepLinearizer(world, T - 1, "fd", fd_eps=eps).linearize(x, u, cond)
    _, Jn = StepLinearizer(world, T - 1, "fd", fd_eps=-eps).linearize(x, u, cond)
    Jc = 0.5 * (Jp + Jn)
    # Central differences are no reference within ~0.05 rad of a joint limit (stiff limit penalty):
    # compare on the steps clear of the limits, and say how many were not.
    lim = world.joint_limits
    clear = np.minimum(x[:, :7] - lim[:, 0], lim[:, 1] - x[:, :7]).min(axis=1) > 0.05
    res["steps_compared"] = int(clear.sum())
    res["steps_near_limits"] = int((~clear).sum())
    res["tape_error"] = err(J_tape[clear], Jc[clear])
    res["fd_error"] = err(J_fd[clear], Jc[clear])
    print(
        f"error vs central differences ({res['steps_compared']} steps clear of joint limits, "
        f"{res['steps_near_limits']} near them left out): tape {res['tape_error']:.2e}, fd one-sided "
        f"{res['fd_error']:.2e}",
        file=log,
    )
    if args.json:
        print(json.dumps(res))
    figures = [v for key, v in res.items() if key.endswith(("_s", "_error"))]
    if args.smoke and not all(math.isfinite(v) for v in figures):
        print(f"smoke: a figure is not finite: {res}", file=sys.stderr)
        return 1
    return 0
