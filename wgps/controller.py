"""Time-varying linear-Gaussian controllers: u_t = K_t x_t + k_t + noise, noise ~ N(0, pol_covar_t)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class LinearGaussianController:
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
    def T(self) -> int:
        return self.K.shape[0]

    def act(self, x: np.ndarray, t: int, noise: np.ndarray | None = None) -> np.ndarray:
        """Actions [W, dU] for states x: [W, dX] at step t; ``noise`` [W, dU] standard normal."""
        u = x @ self.K[t].T + self.k[t]
        if noise is not None:
            u = u + noise @ self.chol_pol_covar[t].T
        return u

    @staticmethod
    def joint_pd(T: int, dX: int, q_target: np.ndarray, kp: np.ndarray, kd: np.ndarray, noise_std: float) -> LinearGaussianController:
        """A PD hold of ``q_target`` (gains per joint [N m/rad], [N m s/rad]) with white torque noise."""
        dU = len(q_target)
        K = np.zeros((T, dU, dX))
        K[:, :, :dU] = -np.diag(kp)
        K[:, :, dU : 2 * dU] = -np.diag(kd)
        k = np.tile(kp * q_target, (T, 1))
        covar = np.tile(noise_std**2 * np.eye(dU), (T, 1, 1))
        return LinearGaussianController(K, k, covar)
