"""The study's cost and its derivatives.

    l(x_t, u_t) = w_l2 d_t^2 + w_log log(d_t^2 + alpha) + w_u |u_t|^2   (+ w_g C_grasp at t = T - 1)

d_t^2 is the sum of squared distances between the 3 gripper points and their 3 targets, i.e. the
squared norm of the eef error block x[14:23]. C_grasp (-10 on success, 1 otherwise) is known only
after the grasp routine: it enters the sample costs (and so the step-size rule), not the
quadratic expansion the LQR step uses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wgps.config import CostConfig

EEF = slice(14, 23)


@dataclass
class CostExpansion:
    """Per-sample cost and its derivatives, [N, T, ...] (float64)."""

    l: np.ndarray
    """[N, T] cost per step (without the grasp term)."""
    lx: np.ndarray
    """[N, T, dX]"""
    lu: np.ndarray
    """[N, T, dU]"""
    lxx: np.ndarray
    """[N, T, dX, dX]"""
    luu: np.ndarray
    """[N, T, dU, dU]"""
    lux: np.ndarray
    """[N, T, dU, dX]"""


class GraspCost:
    """The study's cost on states x: [..., 32] and torques u: [..., 7]."""

    def __init__(self, cfg: CostConfig | None = None):
        self.cfg = cfg or CostConfig()

    def _weights(self, T: int) -> np.ndarray:
        w = np.ones(T)
        w[-1] = self.cfg.final_multiplier
        return w

    def eval(self, x: np.ndarray, u: np.ndarray, gauss_newton: bool = False) -> CostExpansion:
        """Cost and derivatives for x: [N, T, dX], u: [N, T, dU]; exact unless ``gauss_newton``.

        The exact Hessian of log(d^2 + alpha) is negative along the error direction once d^2 > alpha:
        its quadratic model then promises an unbounded gain from overshooting the target, and the LQR
        step can only be kept from following it by a large eta. Gauss-Newton keeps the PSD part.
        """
        c = self.cfg
        N, T, dX = x.shape
        dU = u.shape[2]
        wt = self._weights(T)[None, :]  # [1, T]
        e = x[..., EEF]  # [N, T, 9]
        d2 = np.sum(e * e, axis=-1)
        s = d2 + c.alpha
        l = wt * (c.w_l2 * d2 + c.w_log * np.log(s)) + c.w_u * np.sum(u * u, axis=-1)
        lx = np.zeros((N, T, dX))
        lx[..., EEF] = (wt * (2.0 * c.w_l2 + 2.0 * c.w_log / s))[..., None] * e
        lxx = np.zeros((N, T, dX, dX))
        eye = np.eye(9)
        block = (wt * (2.0 * c.w_l2 + 2.0 * c.w_log / s))[..., None, None] * eye
        if not gauss_newton:
            block = block - (wt * 4.0 * c.w_log / s**2)[..., None, None] * (e[..., :, None] * e[..., None, :])
        lxx[..., EEF, EEF] = block
        lu = 2.0 * c.w_u * u
        luu = np.broadcast_to(2.0 * c.w_u * np.eye(dU), (N, T, dU, dU)).copy()
        lux = np.zeros((N, T, dU, dX))
        return CostExpansion(l, lx, lu, lxx, luu, lux)

    def grasp_term(self, success: np.ndarray) -> np.ndarray:
        """[N] the grasp cost w_g C_grasp, charged at the last step."""
        c = self.cfg
        return c.w_g * np.where(success, c.grasp_success, c.grasp_failure)

    def quadratic(self, x: np.ndarray, u: np.ndarray):
        """The expansion averaged over samples in absolute coordinates (GPS's eval_cost):
        l(xu) ~ 0.5 xu^T Cm xu + xu^T cv + cc, with Cm [T, dX+dU, dX+dU], cv [T, dX+dU], cc [T]."""
        ex = self.eval(x, u, gauss_newton=self.cfg.lqr_hessian == "gauss_newton")
        Cm = np.concatenate(
            [np.concatenate([ex.lxx, np.swapaxes(ex.lux, 2, 3)], axis=3), np.concatenate([ex.lux, ex.luu], axis=3)],
            axis=2,
        )
        cv = np.concatenate([ex.lx, ex.lu], axis=2)
        xu = np.concatenate([x, u], axis=2)
        Cm_xu = np.einsum("ntij,ntj->nti", Cm, xu)
        cc = ex.l - np.sum(xu * cv, axis=2) + 0.5 * np.sum(xu * Cm_xu, axis=2)
        cv = cv - Cm_xu
        return Cm.mean(axis=0), cv.mean(axis=0), cc.mean(axis=0), ex.l
