"""Drawing sample trajectories from a controller in batched worlds."""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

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
    yaw_error: np.ndarray | None = None,
) -> Samples:
    """One trajectory per world: reset to ``conditions [W, 3]``, run ``controller`` for its horizon
    (else the episode's).

    ``condition_index [W]`` labels each sample's condition. ``noisy``: actions carry the
    controller's noise (else its mean action; the standard normal draws are taken from ``rng``
    either way, so a noise-free rollout leaves ``rng`` where a noisy one would).
    ``object_pose_error [W, 3]`` [m] and ``yaw_error [W]`` [rad] mislead the grasp planner (see
    :meth:`World.reset`): the samples' ``x`` stays the true state, their ``obs`` what a policy observed,
    and a controller that ``observes`` acts on the latter.
    Images are rendered when ``render`` is set or the controller needs them; the feature points a
    policy computed from them (:meth:`Controller.last_features`) are kept as the samples' ``obs_features``.
    """
    needs_image = controller.needs_image
    render = render or needs_image
    W, T = world.num_worlds, controller.horizon or world.cfg.sim.horizon
    x = world.reset(conditions, object_pose_error=object_pose_error, yaw_error=yaw_error)
    controller.begin(world)
    X = np.zeros((W, T, x.shape[1]))
    O = np.zeros_like(X) if world.misled else None  # what a policy observes, when it is not x
    U = np.zeros((W, T, DQ))
    images = np.zeros((W, T, world.cfg.camera.height, world.cfg.camera.width, 3), dtype=np.uint8) if render else None
    F = None  # [W, T, F] the acting policy's feature points, if it reports them
    steps = range(T)
    if progress:
        steps = tqdm(steps, desc="sampling", unit="step", leave=False)
    for t in steps:
        X[:, t] = x
        o = x
        if O is not None:
            o = O[:, t] = world.observation(x)
        if render:
            images[:, t] = world.render()
        noise = rng.standard_normal((W, DQ))
        acts_on = o if controller.observes else x
        U[:, t] = controller.act(acts_on, t, noise if noisy else None, image=images[:, t] if needs_image else None)
        f = controller.last_features()
        if f is not None:
            if F is None:
                F = np.zeros((W, T, f.shape[1]), dtype=np.float32)
            F[:, t] = f
        x = world.step(U[:, t])
        fault_point("sample")
    return Samples(
        X,
        U,
        obs_image=images,
        condition=np.asarray(condition_index),
        placement=np.asarray(conditions, dtype=np.float64),
        obs=O,
        obs_features=F,
    )
