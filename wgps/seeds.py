"""Random streams by purpose: every draw of a run comes from its seed and what it is for, so no two purposes
share draws.

A stream is ``np.random.SeedSequence(seed, spawn_key=(purpose, *key))``: the same seed and purpose give
the same draws on any machine and worker, and streams of different purposes (or keys) are independent.
The purposes: ``training`` (placements, believed-pose errors, colours, the samples' noise, the S-step),
``vision`` (the pre-training data set and its held-out split), and the evaluation's two splits, ``dev``
(every tuning run) and ``test`` (the study's sealed split, :mod:`wgps.evaluate.splits`). Before they were
spawned by purpose the vision data set drew from the evaluation's generator: its first 20 cylinder
images stood at the evaluation placements.
"""

from __future__ import annotations

import numpy as np

#: Purpose -> the first word of its streams' spawn key.
PURPOSES = {"training": 0, "vision": 1, "dev": 2, "test": 3}


def seed_key(seed: int, purpose: str, *key: int) -> tuple[int, ...]:
    """The words that name one stream: ``(seed, purpose's number, *key)`` (what a job carries to a worker)."""
    if purpose not in PURPOSES:
        raise ValueError(f"unknown random-stream purpose {purpose!r} (one of {', '.join(PURPOSES)})")
    return (int(seed), PURPOSES[purpose], *(int(k) for k in key))


def generator(words: tuple[int, ...]) -> np.random.Generator:
    """The generator of the stream named by :func:`seed_key`'s ``words``."""
    return np.random.default_rng(np.random.SeedSequence(words[0], spawn_key=tuple(words[1:])))


def stream(seed: int, purpose: str, *key: int) -> np.random.Generator:
    """The generator of ``purpose``'s stream ``key`` under ``seed``."""
    return generator(seed_key(seed, purpose, *key))
