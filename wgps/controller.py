"""What acts in the world: the :class:`Controller` protocol and the time-varying linear-Gaussian controllers.

Every controller (the linear-Gaussian ones, the CNN policy, the evaluation baselines) acts on W
batched worlds at once and is driven by :func:`wgps.sampling.sample`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Controller(Protocol):
    """Actions for W batched worlds, one control step at a time.

    Implementations may subclass this to inherit the defaults (no image, any horizon, nothing to
    prepare).
    """

    needs_image: ClassVar[bool] = False
    """Whether :meth:`act` reads the camera image (the sampler renders it only then)."""
    observes: ClassVar[bool] = False
    """Whether :meth:`act` gets the observation (eef terms against the *believed* grasping posture,
    :meth:`wgps.world.World.observation`) instead of the true state: a policy does, a controller of
    the trajectory optimiser does not."""

    @property
    def horizon(self) -> int | None:
        """Steps this controller is defined for (a time-varying one), or None (any episode length)."""
        return None

    def begin(self, world) -> None:
        """Called after ``world`` is reset for an episode (e.g. to plan from its grasping postures)."""

    def act(
        self, x: np.ndarray, t: int, noise: np.ndarray | None = None, image: np.ndarray | None = None
    ) -> np.ndarray:
        """Torques [W, dU] [N m] for states ``x: [W, dX]`` at step ``t``; ``noise`` [W, dU] standard
        normal draws to shape into the action noise (None: the mean action); ``image`` [W, H, W, 3] uint8."""
        ...

    def last_features(self) -> np.ndarray | None:
        """[W, F] float32 image features the latest :meth:`act` computed (a policy's feature points),
        kept with the samples so that a learner need not compute them again; None: it computes none."""
        return None


@dataclass
class LinearGaussianController(Controller):
    """u_t = K_t x_t + k_t + noise, noise ~ N(0, pol_covar_t)."""

    K: np.ndarray
    """[T, dU, dX] feedback gains."""
    k: np.ndarray
    """[T, dU] open-loop torques [N m]."""
    pol_covar: np.ndarray
    """[T, dU, dU] action noise covariance."""

    def __post_init__(self):
        self.chol_pol_covar = np.linalg.cholesky(self.pol_covar)
        self.inv_pol_covar = np.linalg.inv(self.pol_covar)

    @property
    def horizon(self) -> int:
        return self.K.shape[0]

    def act(
        self, x: np.ndarray, t: int, noise: np.ndarray | None = None, image: np.ndarray | None = None
    ) -> np.ndarray:
        u = x @ self.K[t].T + self.k[t]
        if noise is not None:
            u = u + noise @ self.chol_pol_covar[t].T
        return u

    @staticmethod
    def joint_pd(
        T: int, dX: int, q_target: np.ndarray, kp: np.ndarray, kd: np.ndarray, noise_std: float
    ) -> LinearGaussianController:
        """A PD hold of ``q_target`` (gains per joint [N m/rad], [N m s/rad]) with white torque noise."""
        dU = len(q_target)
        K = np.zeros((T, dU, dX))
        K[:, :, :dU] = -np.diag(kp)
        K[:, :, dU : 2 * dU] = -np.diag(kd)
        k = np.tile(kp * q_target, (T, 1))
        covar = np.tile(noise_std**2 * np.eye(dU), (T, 1, 1))
        return LinearGaussianController(K, k, covar)


class StackedController(Controller):
    """One linear-Gaussian controller per condition, each applied to the worlds of its condition."""

    def __init__(self, ctrls: list[LinearGaussianController], condition_of_world: np.ndarray):
        self.K = np.stack([c.K for c in ctrls])[condition_of_world]  # [W, T, dU, dX]
        self.k = np.stack([c.k for c in ctrls])[condition_of_world]  # [W, T, dU]
        self.chol = np.stack([c.chol_pol_covar for c in ctrls])[condition_of_world]  # [W, T, dU, dU]

    @property
    def horizon(self) -> int:
        return self.K.shape[1]

    def act(
        self, x: np.ndarray, t: int, noise: np.ndarray | None = None, image: np.ndarray | None = None
    ) -> np.ndarray:
        u = np.einsum("wij,wj->wi", self.K[:, t], x) + self.k[:, t]
        if noise is not None:
            u = u + np.einsum("wij,wj->wi", self.chol[:, t], noise)
        return u
