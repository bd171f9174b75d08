"""Drawing sample trajectories from a controller in batched worlds."""

from __future__ import annotations

import numpy as np

from wgps.controller import Controller
from wgps.files import fault_point
from wgps.samples import Samples
from wgps.world import DQ


def sample(
    world,
    controller: Controller,
    conditions: np.ndarray,
    condition_index: np.ndarray,
    rng: np.random.Generator,
    noisy: bool = True,
    render: bool = False,
    progress: bool = False,
    object_pose_error: np.ndarray | None = None,
) -> Samples:
    """One trajectory per world: reset to ``conditions [W, 3]``, run ``controller`` for its horizon
    (else the episode's).

    ``condition_index [W]`` labels each sample's condition. ``noisy``: actions carry the
    controller's noise (else its mean action; the standard normal draws are taken from ``rng``
    either way, so a noise-free rollout leaves ``rng`` where a noisy one would).
    ``object_pose_error [W, 3]`` misleads the grasp planner (see :meth:`World.reset`).
    Images are rendered when ``render`` is set or the controller needs them.
    """
    needs_image = controller.needs_image
    render = render or needs_image
    W, T = world.num_worlds, controller.horizon or world.cfg.sim.horizon
    x = world.reset(conditions, object_pose_error=object_pose_error)
    controller.begin(world)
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
        U[:, t] = controller.act(x, t, noise if noisy else None, image=images[:, t] if needs_image else None)
        x = world.step(U[:, t])
        fault_point("sample")
    return Samples(
        X,
        U,
        obs_image=images,
        condition=np.asarray(condition_index),
        placement=np.asarray(conditions, dtype=np.float64),
    )
