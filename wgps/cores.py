"""How many of this machine's cores a process uses: the worker count's default and the learner's torch threads.

Light on purpose (no Warp, no torch): the commands read it to build their options, and the learner, the
vision pre-training and the workers' pool all use it.
"""

from __future__ import annotations

import os


def default_workers() -> int:
    """One worker per core of this machine."""
    return max(1, os.cpu_count() or 1)


def learner_threads() -> int:
    """Torch threads for the learner's process: ``OMP_NUM_THREADS`` where the user set it (two jobs at
    once on a small machine: 1 each), else one per core. Two processes with a thread per core each on 2
    cores pre-trained the vision net 3.5x slower each than one alone (48 against 14 s per epoch)."""
    try:
        return max(1, int(os.environ.get("OMP_NUM_THREADS", "")))
    except ValueError:
        return default_workers()
