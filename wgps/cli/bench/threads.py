"""Torch threads when jobs share a machine: Adam steps of the vision net, alone and several at once.

    wgps bench threads [--threads 1,2] [--jobs 1,2] [--steps 10] [--json]

Each job trains the pre-training net (``VisionNet``, batch 64 of 150 x 150 images) for a few steps in
its own process, with its torch threads from ``OMP_NUM_THREADS`` as the training command sets them
(``wgps.cores.learner_threads``). It prints ms per step per job and the steps per second of all jobs
together, for each thread count.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

from wgps.cores import learner_threads

USES_WARP = False


def add_arguments(p) -> None:
    p.add_argument("--threads", default="1,2", help="torch threads per job to measure")
    p.add_argument("--jobs", default="1,2", help="jobs at once to measure")
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--json", action="store_true")
    p.add_argument("--one-job", action="store_true", help=argparse.SUPPRESS)  # a job's own process


def one_job(steps: int) -> None:
    # deferred: torch loads only in the jobs' processes
    import torch

    # deferred: torch loads only in the jobs' processes
    from wgps.policy.networks import VisionNet

    torch.set_num_threads(learner_threads())
    torch.manual_seed(0)
    net = VisionNet(150)
    opt = torch.optim.Adam(net.parameters(), 1e-3)
    images, labels = torch.rand(64, 3, 150, 150), torch.rand(64, 18)

    def step():
        loss = ((net(images) - labels) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()

    for _ in range(2):  # warm-up: allocations, oneDNN's kernel choice
        step()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    print(json.dumps({"ms_per_step": (time.perf_counter() - t0) / steps * 1000}))


def run(a) -> int:
    if a.one_job:
        one_job(a.steps)
        return 0
    rows = []
    for jobs in (int(j) for j in a.jobs.split(",")):
        for threads in (int(t) for t in a.threads.split(",")):
            env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
            cmd = [sys.executable, "-m", "wgps", "bench", "threads", "--one-job", "--steps", str(a.steps)]
            procs = [subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, text=True) for _ in range(jobs)]
            ms = [json.loads(proc.communicate()[0].strip().splitlines()[-1])["ms_per_step"] for proc in procs]
            rows.append({"jobs": jobs, "threads": threads, "ms_per_step": ms, "steps_per_s": sum(1000 / m for m in ms)})
    if a.json:
        print(json.dumps(rows, indent=1))
        return 0
    print("| jobs at once | threads each | ms per step, each job | steps/s, all jobs |")
    print("|---|---|---|---|")
    for r in rows:
        each = ", ".join(f"{m:.0f}" for m in r["ms_per_step"])
        print(f"| {r['jobs']} | {r['threads']} | {each} | {r['steps_per_s']:.2f} |")
    return 0
