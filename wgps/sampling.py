"""Drawing sample trajectories from a controller in batched worlds."""

from __future__ import annotations

import numpy as np

from wgps.samples import Samples
from wgps.world import DQ


def sample(world, controller, conditions: np.ndarray, condition_index: np.ndarray, rng: np.random.Generator, render: bool = False, progress: bool = False) -> Samples:
    """One trajectory per world: reset to ``conditions [W, 3]``, run ``controller`` for its T steps.

    ``condition_index [W]`` labels each sample's condition. Actions carry the controller's noise.
    """
    W, T = world.num_worlds, controller.T
    x = world.reset(conditions)
    X = np.zeros((W, T, x.shape[1]))
    U = np.zeros((W, T, DQ))
    images = np.zeros((W, T, world.cfg.camera.height, world.cfg.camera.width, 3), dtype=np.uint8) if render else None
    steps = range(T)
    if progress:
        from tqdm import tqdm

        steps = tqdm(steps, desc="sampling", unit="step", leave=False)
    for t in steps:
        X[:, t] = x
        if render:
            images[:, t] = world.render()
        U[:, t] = controller.act(x, t, rng.standard_normal((W, DQ)))
        x = world.step(U[:, t])
    return Samples(X, U, obs_image=images, condition=np.asarray(condition_index))
