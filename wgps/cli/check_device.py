"""A short end-to-end check of one Warp device (the CUDA path, where a GPU is lent).

    wgps check-device [--device cuda] [--worlds 8]

Builds the world on the device, steps it, renders, runs the scripted grasp on 2 worlds, and
linearises a 6-step trajectory with the tape against finite differences; prints one JSON object
with timings and the Jacobian error, and exits 1 if a check fails.
"""

from __future__ import annotations

import json
import time

import numpy as np

from wgps.config import WorldConfig, load_config


def add_arguments(p) -> None:
    p.add_argument("--device", default="cuda", help="Warp device (cuda, cuda:1, cpu)")
    p.add_argument("--worlds", type=int, default=8, help="worlds stepped and rendered at once")


def run(args) -> int:
    # deferred: the simulator (Warp) loads only when the check runs, not for --help
    from wgps.dynamics.analytic import StepLinearizer
    from wgps.grasp.scripted import scripted_grasp
    from wgps.world import World

    cfg = load_config(WorldConfig, None, [f"sim.device={args.device}"])
    out, ok = {"device": args.device}, True
    t0 = time.perf_counter()
    world = World(cfg, num_worlds=args.worlds)
    out["build_s"] = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    world.step(np.zeros((args.worlds, 7)))
    t0 = time.perf_counter()
    for _ in range(10):
        x = world.step(rng.normal(0, 2, (args.worlds, 7)))
    out["ms_per_control_step"] = 100 * (time.perf_counter() - t0)
    ok &= bool(np.isfinite(x).all())
    img = world.render()
    out["image_shape"] = list(img.shape)
    ok &= img.shape[1:] == (150, 150, 3) and img.std() > 1.0
    grasp_cfg = load_config(
        WorldConfig, None, [f"sim.device={args.device}", "scene.conditions=[[0,0,0],[0.03,-0.03,0.7]]"]
    )
    g = scripted_grasp(World(grasp_cfg, num_worlds=2))
    out["grasp_success"] = g.success.tolist()
    ok &= bool(g.success.all())
    xs, us = x[:1].repeat(5, 0), rng.normal(0, 2, (5, 7))
    _, J = StepLinearizer(world, 5, "tape").linearize(xs, us, np.zeros(3))
    _, Jp = StepLinearizer(world, 5, "fd", fd_eps=3e-3).linearize(xs, us, np.zeros(3))
    _, Jn = StepLinearizer(world, 5, "fd", fd_eps=-3e-3).linearize(xs, us, np.zeros(3))
    cols = list(range(14)) + list(range(32, 39))
    Jc = 0.5 * (Jp + Jn)
    out["tape_error"] = float(np.abs(J[:, :, cols] - Jc[:, :, cols]).max() / np.abs(Jc[:, :, cols]).max())
    ok &= out["tape_error"] < 1e-2
    out["ok"] = bool(ok)
    print(json.dumps(out))
    return 0 if ok else 1
