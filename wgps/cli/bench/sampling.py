"""Where one policy-sampling call spends its time: rendering, the policy's forward pass, the physics.

    wgps bench sampling [--worlds 9] [--json] [--smoke] [--sim.horizon 100] [--section.key VALUE ...]

Runs :func:`wgps.sampling.sample` as training does (the policy acts on each step's rendered image),
with a freshly initialised policy network, and times each part of a control step by wrapping the
World's and the policy's methods on their instances. The policy's forward pass is split into
the uint8-to-float image conversion, the conv layers with the spatial softmax, and the fully
connected layers. The first call is a warm-up (kernel loads, the substep graph's capture).
``--smoke``: one world, 4 steps, every time checked finite.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections import defaultdict

import numpy as np

from wgps.config import WorldConfig, load_config

SHARED = {"config": None, "seed": 0, "smoke": False}
OVERRIDES = True


def _timed(clock: dict, name: str, fn):
    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        out = fn(*args, **kwargs)
        clock[name] += time.perf_counter() - t0
        return out

    return wrapper


def profile_sampling(cfg: WorldConfig, worlds: int, seed: int = 0) -> dict:
    """ms per control step of each part of one sampling call, and of the whole call."""
    # deferred: torch and the simulator (Warp) load only when the benchmark runs, not for --help
    import torch

    # deferred: torch and the simulator (Warp) load only when the benchmark runs, not for --help
    from wgps.policy import networks
    from wgps.policy import policy as policy_module
    from wgps.policy.policy import GaussianPolicy, policy_net
    from wgps.sampling import sample
    from wgps.world import World

    torch.manual_seed(seed)
    world = World(cfg, num_worlds=worlds)
    policy = GaussianPolicy(policy_net(cfg))
    conditions = world.default_conditions()[np.arange(worlds) % len(world.default_conditions())]
    index = np.zeros(worlds, dtype=int)

    def run() -> float:
        rng = np.random.default_rng(seed)
        t0 = time.perf_counter()
        sample(world, policy, conditions, index, rng, noisy=True)
        return time.perf_counter() - t0

    steps = cfg.sim.horizon
    run()  # warm-up
    clock: dict[str, float] = defaultdict(float)
    world.render = _timed(clock, "render", world.render)
    world.step = _timed(clock, "physics step", world.step)
    world.observation = _timed(clock, "observation", world.observation)
    policy.act = _timed(clock, "policy forward", policy.act)
    encoder, fc = policy.net.encoder, policy.net.fc
    encoder.forward = _timed(clock, "  conv layers + softmax", encoder.forward)
    fc.forward = _timed(clock, "  fully connected", fc.forward)
    to_tensor = networks.images_to_tensor
    policy_module.images_to_tensor = _timed(clock, "  image to float", to_tensor)
    try:
        total = run()
    finally:
        policy_module.images_to_tensor = to_tensor
    parts = {k: 1000 * v / steps for k, v in clock.items()}
    named = sum(v for k, v in parts.items() if not k.startswith(" "))
    parts["rest (noise, copies, loop)"] = 1000 * total / steps - named
    return {
        "worlds": worlds,
        "steps": steps,
        "torch_threads": torch.get_num_threads(),
        "ms_per_control_step": 1000 * total / steps,
        "ms_per_image": parts["render"] / worlds,
        "parts_ms_per_control_step": parts,
    }


def add_arguments(p) -> None:
    p.add_argument("--worlds", type=int, default=9, help="worlds sampled at once (an object's share: 3 x 3)")
    p.add_argument("--json", action="store_true")


def run(args) -> int:
    overrides = [*args.overrides, "sim.horizon=4"] if args.smoke else args.overrides
    cfg = load_config(WorldConfig, args.config, overrides)
    r = profile_sampling(cfg, 1 if args.smoke else args.worlds, args.seed)
    if args.smoke and not all(math.isfinite(v) for v in r["parts_ms_per_control_step"].values()):
        print(f"smoke: a time is not finite: {r}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(r))
        return 0
    total = r["ms_per_control_step"]
    print(f"sampling {r['worlds']} worlds x {r['steps']} steps, torch threads {r['torch_threads']}:")
    print(f"{'part':<30} {'ms/step':>9} {'share':>7}")
    for name, ms in r["parts_ms_per_control_step"].items():
        print(f"{name:<30} {ms:9.2f} {ms / total:7.1%}")
    print(f"{'total':<30} {total:9.2f}   ({r['ms_per_image']:.2f} ms per image)")
    return 0
