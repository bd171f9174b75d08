"""Pilot: refine a trained MDGPS policy on its training conditions; after each refinement iteration, the
noise-free grasp offset and successes of the cylinder, the cube and the sphere at fixed placements.

    python results/refine/scripts/pilot.py POLICY.pt [--iterations 6] [--lr 1e-4] [--trust 1] [--out F.jsonl]
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np
import torch

from wgps.config import RefineConfig, with_object
from wgps.mdgps import MDGPSAlgorithm
from wgps.policy.policy import load_policy
from wgps.rollout import run_trials
from wgps.world import World, random_conditions


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("policy")
    p.add_argument("--iterations", type=int, default=6)
    p.add_argument("--lr", type=float, default=1e-4)
    p.add_argument("--trust", type=float, default=1.0)
    p.add_argument("--final-steps", type=int, default=100)
    p.add_argument("--window", type=int, default=32)
    p.add_argument("--samples", type=int, default=3)
    p.add_argument("--placements", type=int, default=6)
    p.add_argument("--out", default="pilot.jsonl")
    a = p.parse_args()
    torch.set_num_threads(1)
    policy, cfg = load_policy(a.policy)
    refine = RefineConfig(a.iterations, a.samples, a.window, a.lr, trust=a.trust, final_steps=a.final_steps)
    cfg = dataclasses.replace(cfg, refine=refine)
    algo = MDGPSAlgorithm(cfg)
    algo.policy.load_state_dict(policy.state_dict())
    placements = random_conditions(a.placements, 0.05, np.random.default_rng(12345))
    worlds = {o: World(with_object(cfg, o), num_worlds=a.placements) for o in ("cylinder", "cube", "sphere")}

    def check() -> dict:
        """Per object: (mean grasp offset [cm], successes) of the policy's noise-free trials."""
        out = {}
        for name, world in worlds.items():
            r = run_trials(world, algo.policy, placements, np.random.default_rng(0), noisy=False)
            out[name] = (float(100 * r.outcome.reach_xy.mean()), int(r.outcome.success.sum()))
        return out

    with open(a.out, "a") as f:
        rows = [{"args": vars(a), "itr": -1, "check": check()}]
        print(rows[-1], flush=True)
        f.write(json.dumps(rows[-1]) + "\n")
        for itr in range(a.iterations):
            stats = algo.refine_iteration(cfg.algorithm.iterations + itr)
            rows.append({"itr": itr, **dataclasses.asdict(stats), "check": check()})
            print(rows[-1], flush=True)
            f.write(json.dumps(rows[-1]) + "\n")
            f.flush()


if __name__ == "__main__":
    main()
