"""GPS's fitted dynamics: per-time-step linear regression with a Normal-inverse-Wishart prior.

The prior comes from a Gaussian mixture over (x_t, u_t, x_{t+1}) of a buffer of recent sample
trajectories (GPS's DynamicsLRPrior + DynamicsPriorGMM; defaults as GPS: a buffer of 20
trajectories, at least 20 points per cluster, at most 50 clusters, prior strength 1; all in
:class:`wgps.config.DynamicsConfig`).
``AnalyticFittedDynamics`` uses the analytic linearisation as the prior instead and corrects it
with the samples.
"""

from __future__ import annotations

import numpy as np

from wgps.config import DynamicsConfig
from wgps.dynamics.base import Dynamics, DynamicsError, LinearDynamics
from wgps.samples import Samples


def _logsumexp(a: np.ndarray, axis: int) -> np.ndarray:
    m = np.max(a, axis=axis, keepdims=True)
    return (m + np.log(np.sum(np.exp(a - m), axis=axis, keepdims=True))).squeeze(axis)


class GMM:
    """A Gaussian mixture fitted by EM (full covariances), as GPS's prior uses it."""

    def __init__(self, seed: int = 0, reg: float = 1e-6):
        self.rng = np.random.default_rng(seed)
        self.reg = reg
        self.mu = self.sigma = self.logmass = None
        self.N = 0

    def log_obs(self, data: np.ndarray) -> np.ndarray:
        """[N, K] log p(x_n, cluster k), all clusters in one batched solve."""
        D = data.shape[1]
        L = np.linalg.cholesky(self.sigma)  # [K, D, D]
        diff = np.linalg.solve(L, (data[None] - self.mu[:, None]).transpose(0, 2, 1))  # [K, D, N]
        logdet = np.sum(np.log(np.diagonal(L, axis1=1, axis2=2)), axis=1)  # [K]
        out = -0.5 * np.sum(diff**2, axis=1) - logdet[:, None] - 0.5 * D * np.log(2 * np.pi)
        return out.T + self.logmass[None]

    def fit(self, data: np.ndarray, K: int, iterations: int) -> None:
        N, D = data.shape
        self.N = N
        # Initialise by random assignment to clusters, as GPS does.
        assign = self.rng.integers(0, K, size=N)
        resp = np.zeros((N, K))
        resp[np.arange(N), assign] = 1.0
        prev = -np.inf
        for _ in range(iterations):
            w = resp.sum(axis=0) + 1e-12
            self.logmass = np.log(w / N)
            self.mu = (resp.T @ data) / w[:, None]
            weighted = resp.T[:, :, None] * data[None]  # [K, N, D]
            second = np.matmul(weighted.transpose(0, 2, 1), data) / w[:, None, None]
            s = second - np.einsum("ki,kj->kij", self.mu, self.mu)
            self.sigma = 0.5 * (s + np.swapaxes(s, 1, 2)) + self.reg * np.eye(D)
            logobs = self.log_obs(data)
            ll = _logsumexp(logobs, axis=1)
            total = ll.sum()
            resp = np.exp(logobs - ll[:, None])
            if abs(total - prev) < 1e-5 * abs(total):
                break
            prev = total

    def inference(self, pts: np.ndarray):
        """NIW prior (mu0, Phi, m, n0) for the points ``pts``, as GPS's GMM.inference."""
        logobs = self.log_obs(pts)
        logwts = _logsumexp(logobs, axis=0) - _logsumexp(logobs.reshape(-1), axis=0)
        wts = np.exp(logwts)
        wts /= wts.sum()
        mu0 = wts @ self.mu
        diff = self.mu - mu0
        Phi = np.einsum("k,kij->ij", wts, self.sigma) + np.einsum("k,ki,kj->ij", wts, diff, diff)
        m = float(self.N)
        n0 = m - 2 - mu0.shape[0]
        return mu0, Phi, m / self.N, n0 / self.N


def gauss_fit_joint_prior(pts, mu0, Phi, m, n0, dX_in: int, sig_reg: np.ndarray):
    """Conditional Gaussian (Fm, fv, covar) of the last block of ``pts`` given the first ``dX_in`` columns,
    under a Normal-inverse-Wishart prior (mu0, Phi, m, n0)."""
    N = pts.shape[0]
    mun = pts.mean(axis=0)
    diff = pts - mun
    empsig = diff.T @ diff / N
    empsig = 0.5 * (empsig + empsig.T)
    sigma = (N * empsig + Phi + (N * m) / (N + m) * np.outer(mun - mu0, mun - mu0)) / (N + n0)
    sigma = 0.5 * (sigma + sigma.T) + sig_reg
    a, b = slice(0, dX_in), slice(dX_in, None)
    Fm = np.linalg.solve(sigma[a, a], sigma[a, b]).T
    fv = mun[b] - Fm @ mun[a]
    covar = sigma[b, b] - Fm @ sigma[a, a] @ Fm.T
    return Fm, fv, 0.5 * (covar + covar.T)


def _check_samples(samples: Samples, what: str) -> None:
    if samples.N < 2:
        raise DynamicsError(f"{what} needs at least 2 sample trajectories per fit, got {samples.N}")
    if samples.T < 2:
        raise DynamicsError(f"{what} needs trajectories of at least 2 steps, got T = {samples.T}")


class FittedDynamics(Dynamics):
    """GPS's linear regression per time step with a GMM prior over a buffer of recent samples.

    The buffer and the mixture's random state are kept between fits: one instance per condition.
    """

    def __init__(self, cfg: DynamicsConfig | None = None, seed: int = 0):
        self.cfg = cfg or DynamicsConfig(kind="fitted")
        self.buffer: list[Samples] = []
        self.gmm = GMM(seed, self.cfg.regularization)

    @classmethod
    def build(cls, cfg, world, horizon: int) -> FittedDynamics:
        return cls(cfg.dynamics, seed=cfg.seed)

    def state_dict(self) -> dict:
        return {"buffer": list(self.buffer), "gmm_rng": self.gmm.rng.bit_generator.state}

    def load_state_dict(self, state: dict) -> None:
        self.buffer = list(state["buffer"])
        self.gmm.rng.bit_generator.state = state["gmm_rng"]

    def update_prior(self, samples: Samples) -> None:
        c = self.cfg
        self.buffer.append(Samples(samples.x, samples.u))  # the mixture reads states and actions alone
        keep, count = [], 0
        for s in reversed(self.buffer):  # the most recent trajectories, at most buffer_trajectories
            if count >= c.buffer_trajectories:
                break
            take = min(s.N, c.buffer_trajectories - count)
            keep.append(s.take(slice(s.N - take, s.N)))
            count += take
        self.buffer = list(reversed(keep))
        data = np.concatenate([self._points(s) for s in self.buffer])
        if len(data) < 2 * c.min_samples_per_cluster:
            raise DynamicsError(
                f"fitted dynamics: {len(data)} transitions in the buffer, the mixture prior needs at least "
                f"{2 * c.min_samples_per_cluster} (min_samples_per_cluster = {c.min_samples_per_cluster})"
            )
        K = int(max(2, min(c.max_clusters, len(data) // c.min_samples_per_cluster)))
        self.gmm.fit(data, K, c.em_iterations)

    @staticmethod
    def _points(s: Samples) -> np.ndarray:
        return np.concatenate([s.x[:, :-1], s.u[:, :-1], s.x[:, 1:]], axis=-1).reshape(-1, 2 * s.dX + s.dU)

    def fit(self, samples: Samples) -> LinearDynamics:
        _check_samples(samples, "fitted dynamics")
        self.update_prior(samples)
        T, dX, dU = samples.T, samples.dX, samples.dU
        Fm = np.zeros((T, dX, dX + dU))
        fv = np.zeros((T, dX))
        covar = np.zeros((T, dX, dX))
        sig_reg = np.zeros((2 * dX + dU, 2 * dX + dU))
        sig_reg[: dX + dU, : dX + dU] = self.cfg.regularization * np.eye(dX + dU)
        for t in range(T - 1):
            pts = np.concatenate([samples.x[:, t], samples.u[:, t], samples.x[:, t + 1]], axis=1)
            mu0, Phi, m, n0 = self.gmm.inference(pts)
            m, n0 = m * self.cfg.prior_strength, n0 * self.cfg.prior_strength
            Phi = Phi * m
            Fm[t], fv[t], covar[t] = gauss_fit_joint_prior(pts, mu0, Phi, m, n0, dX + dU, sig_reg)
        Fm[-1], fv[-1], covar[-1] = Fm[-2], fv[-2], covar[-2]
        return LinearDynamics(Fm, fv, nearest_psd(covar, self.cfg.regularization)).check()


def nearest_psd(covar: np.ndarray, floor: float) -> np.ndarray:
    """[T, d, d] covariances with eigenvalues clipped at ``floor`` (the Schur complement of a
    regularised joint covariance can dip slightly below zero)."""
    w, V = np.linalg.eigh(covar)
    return np.einsum("tij,tj,tkj->tik", V, np.maximum(w, floor), V)


class AnalyticFittedDynamics(Dynamics):
    """The analytic linearisation as the prior mean, corrected by the samples.

    Per time step, Bayesian linear regression of x_{t+1} on [x_t, u_t, 1] with a Gaussian prior
    centred on the analytic model [Fm fv], whose precision is ``prior_samples`` pseudo-samples
    spread like the samples' own (x, u) over the whole trajectory (so directions the few samples
    at one step do not explore stay analytic). Where contacts make the analytic Jacobian wrong,
    enough samples pull the fit away from it. The noise is the posterior residual covariance,
    shrunk towards the analytic model's.
    """

    shared = True

    def __init__(self, analytic, prior_samples: float = 20.0, regularization: float = 1e-6):
        self.analytic = analytic
        self.prior_samples = prior_samples
        self.reg = regularization

    @classmethod
    def build(cls, cfg, world, horizon: int) -> AnalyticFittedDynamics:
        # deferred: the analytic model needs Warp and the World; the fitted kind alone runs without them
        from wgps.dynamics.analytic import AnalyticDynamics

        d = cfg.dynamics
        return cls(
            AnalyticDynamics.build(cfg, world, horizon),
            prior_samples=d.analytic_prior_samples,
            regularization=d.regularization,
        )

    def fit(self, samples: Samples) -> LinearDynamics:
        _check_samples(samples, "analytic+fitted dynamics")
        A = self.analytic.fit(samples)
        N, T, dX, dU = samples.N, samples.T, samples.dX, samples.dU
        Fm, fv, covar = A.Fm.copy(), A.fv.copy(), A.dyn_covar.copy()
        xu_all = np.concatenate([samples.x, samples.u], axis=-1)  # [N, T, D]
        spread = xu_all.reshape(-1, dX + dU).var(axis=0) + self.reg
        n0 = self.prior_samples
        for t in range(T - 1):
            xu = xu_all[:, t]
            mean = xu.mean(axis=0)
            Z = np.concatenate([xu - mean, np.ones((N, 1))], axis=1)  # centred: the bias is the mean response
            Y = samples.x[:, t + 1]
            W_prior = np.concatenate([A.Fm[t], (A.Fm[t] @ mean + A.fv[t])[:, None]], axis=1)  # [dX, D + 1]
            G = n0 * np.diag(np.concatenate([spread, [1.0]]))
            W = np.linalg.solve(Z.T @ Z + G, Z.T @ Y + G @ W_prior.T).T
            Fm[t] = W[:, :-1]
            fv[t] = W[:, -1] - Fm[t] @ mean
            r = Y - Z @ W.T
            covar[t] = (r.T @ r + n0 * A.dyn_covar[t]) / (N + n0)
        Fm[-1], fv[-1], covar[-1] = Fm[-2], fv[-2], covar[-2]
        return LinearDynamics(Fm, fv, 0.5 * (covar + np.swapaxes(covar, 1, 2))).check()
