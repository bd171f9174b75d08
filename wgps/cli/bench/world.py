"""Benchmark the world: control steps per second for batches of worlds, and milliseconds per image.

    wgps bench world [--worlds 1,10,100] [--steps 20] [--json] [--smoke] [--section.key VALUE ...]

A control step is one 40 Hz torque command (sim.substeps physics substeps, with collision detection
every substep). Random torques keep the arm moving; the first two steps of each batch are a warm-up
(the second captures the substep graph). Each batch runs with ``sim.graph_capture`` as configured
and with it off, in the same run: the speed-up of replaying the captured graph. ``--smoke``: one world, two steps, every
figure checked finite.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time

import numpy as np

from wgps.config import WorldConfig, load_config

SHARED = {"config": None, "smoke": False}
OVERRIDES = True


def bench_steps(cfg, worlds: int, steps: int) -> dict:
    # deferred: the simulator (Warp) loads only when the benchmark runs, not for --help
    from wgps.world import World

    world = World(cfg, num_worlds=worlds)
    rng = np.random.default_rng(0)
    for _ in range(2):
        world.step(rng.normal(0, 2.0, (worlds, 7)))
    t0 = time.perf_counter()
    for _ in range(steps):
        world.step(rng.normal(0, 2.0, (worlds, 7)))
    dt = (time.perf_counter() - t0) / steps
    return {"worlds": worlds, "ms_per_control_step": 1000 * dt, "world_steps_per_s": worlds / dt, "world": world}


def bench_render(world, repeats: int) -> float:
    world.render()
    t0 = time.perf_counter()
    for _ in range(repeats):
        world.render()
    return 1000 * (time.perf_counter() - t0) / (repeats * world.num_worlds)


def add_arguments(p) -> None:
    p.add_argument("--worlds", default="1,10,100", help="batch sizes, comma-separated")
    p.add_argument("--steps", type=int, default=20, help="control steps timed per batch")
    p.add_argument("--json", action="store_true")


def run(args) -> int:
    cfg = load_config(WorldConfig, args.config, args.overrides)
    worlds, steps = ("1", 2) if args.smoke else (args.worlds, args.steps)
    result = {"device": cfg.sim.device, "substeps": cfg.sim.substeps, "control_hz": cfg.sim.control_hz, "batches": []}
    render_world = None
    plain_cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, graph_capture=False))
    for w in [int(v) for v in worlds.split(",")]:
        r = bench_steps(cfg, w, steps)
        world = r.pop("world")
        plain = bench_steps(plain_cfg, w, steps)
        plain.pop("world")
        r["graph_capture"] = cfg.sim.graph_capture
        r["ms_per_control_step_plain"] = plain["ms_per_control_step"]
        r["speedup_over_plain"] = plain["ms_per_control_step"] / r["ms_per_control_step"]
        if render_world is None or w == 10:
            render_world = world
        result["batches"].append(r)
        if not args.json:
            print(
                f"{w:>5} worlds: {r['ms_per_control_step']:8.1f} ms per control step, "
                f"{r['world_steps_per_s']:8.0f} world-steps/s (capture {'on' if cfg.sim.graph_capture else 'off'}; "
                f"plain launches {plain['ms_per_control_step']:.1f} ms, x{r['speedup_over_plain']:.2f})",
                flush=True,
            )
    result["ms_per_image"] = bench_render(render_world, 1 if args.smoke else 3)
    result["image_worlds"] = render_world.num_worlds
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"rendering: {result['ms_per_image']:.1f} ms per 150x150 image ({render_world.num_worlds} views per call)"
        )
    figures = [result["ms_per_image"]] + [v for b in result["batches"] for v in b.values() if isinstance(v, float)]
    if args.smoke and not all(math.isfinite(v) and v > 0 for v in figures):
        print(f"smoke: a figure is not finite and positive: {result}", file=sys.stderr)
        return 1
    return 0
