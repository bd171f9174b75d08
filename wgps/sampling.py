"""Drawing sample trajectories from a controller in batched worlds."""

from __future__ import annotations

import numpy as np

from wgps.samples import Samples
from wgps.world import DQ


def sample(
    world, controller, conditions: np.ndarray, condition_index: np.ndarray, rng: np.random.Generator, render: bool = False, progress: bool = False, object_pose_error: np.ndarray | None = None
) -> Samples:
    """One trajectory per world: reset to ``conditions [W, 3]``, run ``controller`` for its T steps (a policy: the horizon).

    ``condition_index [W]`` labels each sample's condition. Actions carry the controller's noise.
    ``object_pose_error [W, 3]`` misleads the grasp planner (see :meth:`World.reset`).
    A controller with ``needs_image`` (the policy) acts on the camera image too, which is then rendered.
    """
    needs_image = getattr(controller, "needs_image", False)
    render = render or needs_image
    W, T = world.num_worlds, getattr(controller, "T", world.cfg.sim.horizon)  # the policy has no horizon of its own
    x = world.reset(conditions, object_pose_error=object_pose_error)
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
        noise = rng.standard_normal((W, DQ))
        U[:, t] = controller.act(x, t, noise, image=images[:, t]) if needs_image else controller.act(x, t, noise)
        x = world.step(U[:, t])
    return Samples(X, U, obs_image=images, condition=np.asarray(condition_index))
