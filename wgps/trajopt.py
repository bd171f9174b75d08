"""KL-constrained LQR (the MDGPS C-step): improve a linear-Gaussian controller on linear dynamics.

The KL divergence to a reference controller (the previous one when optimising trajectories
alone; the policy's linearisation under MDGPS) is folded into the cost with the dual variable
eta; eta is searched (log-space bracketing) until |KL - epsilon| < 0.1 epsilon, with
epsilon = kl_step * step multiplier * T. A non-positive-definite Q_uu raises eta; past max_eta
the step fails with a clear error. As in GPS's TrajOptLQRPython, everything is float64 numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wgps.config import TrajOptConfig
from wgps.controller import LinearGaussianController
from wgps.dynamics.base import LinearDynamics
from wgps.errors import WgpsError


class TrajOptError(WgpsError):
    """The trajectory optimisation cannot proceed."""


@dataclass
class TrajInfo:
    """What the C-step knows about one condition: dynamics, cost expansion, initial state."""

    dynamics: LinearDynamics
    Cm: np.ndarray
    """[T, dX+dU, dX+dU] cost Hessian (absolute coordinates)."""
    cv: np.ndarray
    """[T, dX+dU] cost gradient (absolute coordinates)."""
    cc: np.ndarray
    """[T] cost constant."""
    x0mu: np.ndarray
    """[dX] initial state mean."""
    x0sigma: np.ndarray
    """[dX, dX] initial state covariance."""


def init_controller(
    T: int, dX: int, q0: np.ndarray, inertia: np.ndarray, cfg: TrajOptConfig
) -> LinearGaussianController:
    """A noisy PD hold of the initial pose q0 (gains from the arm's diagonal inertia), around gravity compensation."""
    w = cfg.init_pd_omega
    ctrl = LinearGaussianController.joint_pd(
        T, dX, q0, inertia * w * w, 2.0 * w * inertia, noise_std=np.sqrt(cfg.init_var)
    )
    return ctrl


def forward(ctrl: LinearGaussianController, info: TrajInfo) -> tuple[np.ndarray, np.ndarray]:
    """Trajectory distribution (mu [T, dX+dU], sigma [T, dX+dU, dX+dU]) of ``ctrl`` under the dynamics."""
    dyn = info.dynamics
    T, dX, dU = dyn.T, dyn.dX, dyn.dU
    mu = np.zeros((T, dX + dU))
    sigma = np.zeros((T, dX + dU, dX + dU))
    mu_x, sig_x = info.x0mu, info.x0sigma
    for t in range(T):
        K, k = ctrl.K[t], ctrl.k[t]
        mu[t, :dX] = mu_x
        mu[t, dX:] = K @ mu_x + k
        sigma[t, :dX, :dX] = sig_x
        sigma[t, :dX, dX:] = sig_x @ K.T
        sigma[t, dX:, :dX] = K @ sig_x
        sigma[t, dX:, dX:] = K @ sig_x @ K.T + ctrl.pol_covar[t]
        if t < T - 1:
            F = dyn.Fm[t]
            mu_x = F @ mu[t] + dyn.fv[t]
            sig_x = F @ sigma[t] @ F.T + dyn.dyn_covar[t]
            sig_x = 0.5 * (sig_x + sig_x.T)
    return mu, sigma


def kl_divergence(
    mu: np.ndarray, sigma: np.ndarray, new: LinearGaussianController, ref: LinearGaussianController
) -> float:
    """KL(new || ref) summed over t, under new's state distribution (GPS's traj_distr_kl)."""
    T = mu.shape[0]
    dU = new.k.shape[1]
    dX = mu.shape[1] - dU
    total = 0.0
    for t in range(T):
        mx, sx = mu[t, :dX], sigma[t, :dX, :dX]
        Kd = new.K[t] - ref.K[t]
        kd = new.k[t] - ref.k[t]
        ipc = ref.inv_pol_covar[t]
        logdet_ref = 2.0 * np.sum(np.log(np.diag(ref.chol_pol_covar[t])))
        logdet_new = 2.0 * np.sum(np.log(np.diag(new.chol_pol_covar[t])))
        mean_diff = Kd @ mx + kd
        kl = 0.5 * (
            np.trace(ipc @ new.pol_covar[t])
            + mean_diff @ ipc @ mean_diff
            + np.trace(Kd.T @ ipc @ Kd @ sx)
            - dU
            + logdet_ref
            - logdet_new
        )
        total += max(kl, 0.0)
    return float(total)


def _kl_cost_terms(ref: LinearGaussianController, dX: int):
    """Quadratic expansion [T, dX+dU, dX+dU], [T, dX+dU] of -log ref(u | x) (the KL's cost part)."""
    T, dU = ref.k.shape
    Cm = np.zeros((T, dX + dU, dX + dU))
    cv = np.zeros((T, dX + dU))
    for t in range(T):
        K, k, ipc = ref.K[t], ref.k[t], ref.inv_pol_covar[t]
        Cm[t, :dX, :dX] = K.T @ ipc @ K
        Cm[t, :dX, dX:] = -K.T @ ipc
        Cm[t, dX:, :dX] = -ipc @ K
        Cm[t, dX:, dX:] = ipc
        cv[t, :dX] = K.T @ ipc @ k
        cv[t, dX:] = -ipc @ k
    return Cm, cv


def backward(
    info: TrajInfo, ref: LinearGaussianController, eta: float, cfg: TrajOptConfig
) -> tuple[LinearGaussianController, float]:
    """LQR backward pass on cost / (eta + m) + eta / (eta + m) * KL terms; raises eta where Q_uu is not PD."""
    dyn = info.dynamics
    T, dX, dU = dyn.T, dyn.dX, dyn.dU
    KLm, KLv = _kl_cost_terms(ref, dX)
    while True:
        div = eta + cfg.entropy_multiplier
        Cm = info.Cm / div + KLm * (eta / div)
        cv = info.cv / div + KLv * (eta / div)
        K = np.zeros((T, dU, dX))
        k = np.zeros((T, dU))
        pol_covar = np.zeros((T, dU, dU))
        Vxx = np.zeros((dX, dX))
        Vx = np.zeros(dX)
        failed = False
        for t in range(T - 1, -1, -1):
            Qtt = Cm[t].copy()
            Qt = cv[t].copy()
            if t < T - 1:
                F = dyn.Fm[t]
                Qtt += F.T @ Vxx @ F
                Qt += F.T @ (Vx + Vxx @ dyn.fv[t])
            Qtt = 0.5 * (Qtt + Qtt.T)
            Quu, Qux, Qu = Qtt[dX:, dX:], Qtt[dX:, :dX], Qt[dX:]
            try:
                L = np.linalg.cholesky(Quu)
            except np.linalg.LinAlgError:
                failed = True
                break
            inv_L = np.linalg.inv(L)
            inv_Quu = inv_L.T @ inv_L
            pol_covar[t] = inv_Quu
            K[t] = -inv_Quu @ Qux
            k[t] = -inv_Quu @ Qu
            Vxx = Qtt[:dX, :dX] + Qtt[:dX, dX:] @ K[t]
            Vx = Qt[:dX] + Qtt[:dX, dX:] @ k[t]
            Vxx = 0.5 * (Vxx + Vxx.T)
        if not failed:
            return LinearGaussianController(K, k, 0.5 * (pol_covar + np.swapaxes(pol_covar, 1, 2))), eta
        # Q_uu not positive definite: more weight on the (convex) KL term.
        eta = eta + 1.0 if eta < 1.0 else 2.0 * eta
        if eta > cfg.max_eta:
            raise TrajOptError(f"LQR backward pass: Q_uu is not positive definite even at eta = {cfg.max_eta:g}")


def _preferred(kl: float, best_kl: float, bound: float) -> bool:
    """Whether a step with KL ``kl`` beats one with ``best_kl`` under the bound."""
    if (kl <= bound) != (best_kl <= bound):
        return kl <= bound
    return kl > best_kl if kl <= bound else kl < best_kl


def update(info: TrajInfo, ref: LinearGaussianController, step_mult: float, cfg: TrajOptConfig, eta: float = 1.0):
    """The KL-constrained step: (new controller, eta, KL achieved, KL bound)."""
    T = info.dynamics.T
    epsilon = cfg.kl_step * step_mult * T
    min_eta, max_eta = cfg.min_eta, cfg.max_eta
    eta = float(np.clip(eta, min_eta, max_eta))
    best = None
    for _ in range(cfg.max_dual_iterations):
        ctrl, eta = backward(info, ref, eta, cfg)
        mu, sigma = forward(ctrl, info)
        kl = kl_divergence(mu, sigma, ctrl, ref)
        con = kl - epsilon
        # Keep the best iterate: the largest KL within the bound, else the smallest violation
        # (an unstable linear model can make the KL non-monotone in eta).
        if best is None or _preferred(kl, best[2], 1.1 * epsilon):
            best = (ctrl, eta, kl)
        if abs(con) < 0.1 * epsilon:
            break
        if con < 0:  # eta too large: the constraint is slack
            max_eta = eta
            if eta <= cfg.min_eta * 1.0001:
                break  # constraint inactive even with the smallest eta
            eta = max(np.sqrt(min_eta * max_eta), 0.1 * max_eta)
        else:
            min_eta = eta
            if eta >= cfg.max_eta:
                raise TrajOptError(f"KL constraint cannot be met: KL {kl:.3g} > {epsilon:.3g} at eta = {eta:g}")
            eta = min(np.sqrt(min_eta * max_eta), 10.0 * min_eta)
    ctrl, eta, kl = best
    return ctrl, eta, kl, epsilon


def estimate_cost(ctrl: LinearGaussianController, info: TrajInfo) -> float:
    """Expected cost of ``ctrl`` under the linear-Gaussian model (Laplace approximation)."""
    mu, sigma = forward(ctrl, info)
    total = 0.0
    for t in range(mu.shape[0]):
        total += (
            0.5 * mu[t] @ info.Cm[t] @ mu[t] + mu[t] @ info.cv[t] + info.cc[t] + 0.5 * np.sum(info.Cm[t] * sigma[t])
        )
    return float(total)


def new_step_multiplier(
    prev_cost: float, predicted_cost: float, actual_cost: float, step_mult: float, cfg: TrajOptConfig
) -> float:
    """GPS's rule: grow the step when the model predicted the improvement well, shrink it when not."""
    predicted_impr = prev_cost - predicted_cost
    actual_impr = prev_cost - actual_cost
    mult = predicted_impr / (2.0 * max(1e-4, predicted_impr - actual_impr))
    mult = float(np.clip(mult, 0.1, 5.0))
    return float(np.clip(mult * step_mult, cfg.min_step_mult, cfg.max_step_mult))
