"""The dynamics interface: time-varying linear-Gaussian models fitted to samples.

    x_{t+1} ~ N(Fm[t] @ [x_t; u_t] + fv[t], dyn_covar[t])

``Dynamics.fit(samples) -> LinearDynamics`` is all the trajectory optimiser sees; analytic
(Newton's differentiable step), fitted (GPS's regression with a GMM prior) and analytic+fitted
are interchangeable implementations.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from wgps.errors import WgpsError
from wgps.samples import Samples


class DynamicsError(WgpsError):
    """The dynamics cannot be fitted from what was given."""


@dataclass
class LinearDynamics:
    """Time-varying linear-Gaussian dynamics (float64). Step t maps (x_t, u_t) to x_{t+1}; the
    last step (t = T - 1) has no successor and is a copy of the one before it."""

    Fm: np.ndarray
    """[T, dX, dX+dU]"""
    fv: np.ndarray
    """[T, dX]"""
    dyn_covar: np.ndarray
    """[T, dX, dX]"""

    @property
    def T(self) -> int:
        return self.Fm.shape[0]

    @property
    def dX(self) -> int:
        return self.Fm.shape[1]

    @property
    def dU(self) -> int:
        return self.Fm.shape[2] - self.Fm.shape[1]

    def predict(self, x: np.ndarray, u: np.ndarray, t: int) -> np.ndarray:
        """Mean of x_{t+1} for x: [..., dX], u: [..., dU]."""
        return np.concatenate([x, u], axis=-1) @ self.Fm[t].T + self.fv[t]

    def check(self) -> LinearDynamics:
        T, dX, dXU = self.Fm.shape
        if self.fv.shape != (T, dX) or self.dyn_covar.shape != (T, dX, dX) or dXU <= dX:
            raise DynamicsError(
                f"inconsistent LinearDynamics shapes {self.Fm.shape}, {self.fv.shape}, {self.dyn_covar.shape}"
            )
        if not (np.isfinite(self.Fm).all() and np.isfinite(self.fv).all() and np.isfinite(self.dyn_covar).all()):
            raise DynamicsError("dynamics fit produced non-finite values")
        return self


class Dynamics(ABC):
    """Fits :class:`LinearDynamics` to samples; the implementations are interchangeable.

    Each is built by :func:`wgps.dynamics.make_dynamics` through its ``build(cfg, world, horizon)``
    and owns whatever it keeps between fits (``state_dict`` / ``load_state_dict``, part of a
    training checkpoint). ``shared`` says whether one instance may serve every condition of a World
    (nothing kept between fits); otherwise each condition gets its own.
    """

    shared: ClassVar[bool] = False

    @classmethod
    @abstractmethod
    def build(cls, cfg, world, horizon: int) -> Dynamics:
        """The model for ``cfg`` (a WorldConfig), linearising ``world``'s step over ``horizon`` steps."""

    @abstractmethod
    def fit(self, samples: Samples) -> LinearDynamics: ...

    def state_dict(self) -> dict:
        """What this model keeps between fits, to resume exactly (nothing by default)."""
        return {}

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` returned."""


def residual_covariance(
    dyn_Fm: np.ndarray, dyn_fv: np.ndarray, samples: Samples, floor: float, prior_strength: float = 1.0
) -> np.ndarray:
    """[T, dX, dX] covariance of the one-step residuals of ``samples`` under (Fm, fv), plus ``floor * I``.

    With N samples the per-step estimate is shrunk towards the time-average of all steps (weight
    ``prior_strength`` samples' worth), so a handful of samples still gives a usable covariance.
    """
    x, u = samples.x, samples.u
    N, T, dX = x.shape
    cov = np.zeros((T, dX, dX))
    xu = np.concatenate([x[:, :-1], u[:, :-1]], axis=-1)  # [N, T-1, dX+dU]
    pred = np.einsum("tij,ntj->nti", dyn_Fm[:-1], xu) + dyn_fv[None, :-1]
    r = x[:, 1:] - pred  # [N, T-1, dX]
    per_t = np.einsum("nti,ntj->tij", r, r) / max(N, 1)
    mean_cov = per_t.mean(axis=0)
    cov[:-1] = (N * per_t + prior_strength * mean_cov) / (N + prior_strength)
    cov[-1] = cov[-2]
    cov += floor * np.eye(dX)
    return 0.5 * (cov + np.swapaxes(cov, 1, 2))
