"""Extended Thompson sampling (xTS, docs/method.md §2), batched over participants and arms.

Every participant ``n`` keeps, for each arm ``a``, a Gaussian posterior ``N(mu[n,a], Sigma[n,a])``
over linear reward weights of the feature vector ``x = [1, obs]``. Each day it samples
``theta_a ~ N(mu_a, Sigma_a)``, scores ``u_a = theta_a^T x + beta_a`` and acts ``argmax_a u_a``.
After the reward ``r`` only the chosen arm is updated, by the rank-one form of
``Sigma <- sigma^2 (x x^T + sigma^2 Sigma^-1)^-1``, ``mu <- Sigma (x r / sigma^2 + Sigma^-1 mu)``.

Implementation choices (documented, exact):

* ``theta_a^T x`` with ``theta_a ~ N(mu_a, Sigma_a)`` is the scalar ``N(mu_a^T x, x^T Sigma_a x)``,
  so the sampler draws that scalar directly; the action distribution is identical to sampling the
  whole weight vector, at a fraction of the cost.
* The probability of the chosen action, ``P(argmax_b u_b = a)``, is computed by Gauss-Hermite
  quadrature of ``∫ φ(z) Π_{b≠a} Φ((m_a + s_a z - m_b) / s_b) dz`` with ``PolicyConfig.probability_nodes``
  nodes (64 by default), not by Monte Carlo; a test checks it against 200k Monte Carlo draws.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr


@dataclass
class GaussianPrior:
    """Per-arm Gaussian prior over reward weights: ``mean (A, F)``, ``cov (A, F, F)``."""

    mean: np.ndarray
    cov: np.ndarray

    @classmethod
    def broad(cls, num_actions: int, num_features: int, mean: float = 0.0, variance: float = 100.0) -> "GaussianPrior":
        return cls(np.full((num_actions, num_features), float(mean)),
                   np.broadcast_to(variance * np.eye(num_features), (num_actions, num_features, num_features)).copy())

    @property
    def num_actions(self) -> int:
        return self.mean.shape[0]

    @property
    def num_features(self) -> int:
        return self.mean.shape[1]

    def to_dict(self) -> dict:
        return {"mean": self.mean.tolist(), "cov": self.cov.tolist()}

    @classmethod
    def from_dict(cls, data: dict) -> "GaussianPrior":
        return cls(np.asarray(data["mean"], dtype=float), np.asarray(data["cov"], dtype=float))


def fit_linear_prior(features: np.ndarray, actions: np.ndarray, rewards: np.ndarray, base: GaussianPrior,
                     noise_sd: float) -> GaussianPrior:
    """Closed-form Bayesian linear regression of reward on ``x``, per arm, from ``base``.

    ``features (n, F)`` are full feature vectors (intercept included), ``actions (n,)``,
    ``rewards (n,)``. Used for the MRT prior and the TS(Update) refits.
    """
    A, F = base.mean.shape
    mean = np.empty_like(base.mean)
    cov = np.empty_like(base.cov)
    inv_var = 1.0 / noise_sd**2
    for a in range(A):
        sel = actions == a
        X, y = features[sel], rewards[sel]
        prior_precision = np.linalg.inv(base.cov[a])
        precision = prior_precision + inv_var * X.T @ X
        cov[a] = np.linalg.inv(precision)
        cov[a] = 0.5 * (cov[a] + cov[a].T)
        mean[a] = cov[a] @ (prior_precision @ base.mean[a] + inv_var * X.T @ y)
    return GaussianPrior(mean, cov)


_GH_CACHE: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _gauss_hermite(nodes: int) -> tuple[np.ndarray, np.ndarray]:
    if nodes not in _GH_CACHE:
        z, w = np.polynomial.hermite_e.hermegauss(nodes)
        _GH_CACHE[nodes] = (z, w / np.sqrt(2.0 * np.pi))
    return _GH_CACHE[nodes]


def argmax_probability(means: np.ndarray, sds: np.ndarray, chosen: np.ndarray, nodes: int = 64) -> np.ndarray:
    """``P(argmax_b U_b = chosen)`` for independent ``U_b ~ N(means[:, b], sds[:, b]^2)``; shape ``(N,)``."""
    z, w = _gauss_hermite(nodes)
    idx = np.arange(means.shape[0])
    m_a = means[idx, chosen][:, None, None]
    s_a = sds[idx, chosen][:, None, None]
    u = m_a + s_a * z[None, :, None]  # (N, K, 1)
    cdf = ndtr((u - means[:, None, :]) / sds[:, None, :])  # (N, K, A)
    cdf[idx, :, chosen] = 1.0
    return np.clip(np.prod(cdf, axis=2) @ w, 0.0, 1.0)


class ThompsonCohort:
    """xTS state of ``N`` participants.

    Parameters
    ----------
    prior: the prior every participant starts the episode from.
    beta: ``(N, A)`` action biases (``beta[:, 0]`` is forced to 0).
    noise_sd: ``(N, A)`` reward-noise standard deviations ``sigma_a``.
    """

    def __init__(self, prior: GaussianPrior, beta: np.ndarray, noise_sd: np.ndarray, probability_nodes: int = 64):
        n = beta.shape[0]
        self.mean = np.broadcast_to(prior.mean, (n, *prior.mean.shape)).copy()
        self.cov = np.broadcast_to(prior.cov, (n, *prior.cov.shape)).copy()
        self.beta = np.array(beta, dtype=float)
        self.beta[:, 0] = 0.0
        self.noise_var = np.asarray(noise_sd, dtype=float) ** 2
        self.nodes = probability_nodes
        self._rows = np.arange(n)

    def utility_moments(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and sd of ``u_a = theta_a^T x + beta_a`` for every participant and arm, ``(N, A)`` each."""
        m = np.einsum("naf,nf->na", self.mean, x) + self.beta
        v = np.einsum("nf,nafg,ng->na", x, self.cov, x)
        return m, np.sqrt(np.maximum(v, 1e-18))

    def act(self, x: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Sampled actions ``(N,)`` and the probability of each chosen action under the sampler."""
        m, s = self.utility_moments(x)
        u = m + s * rng.standard_normal(m.shape)
        actions = np.argmax(u, axis=1)
        return actions, argmax_probability(m, s, actions, self.nodes)

    def update(self, x: np.ndarray, actions: np.ndarray, rewards: np.ndarray, mask: np.ndarray) -> None:
        """Rank-one Bayesian update of the chosen arm of each participant where ``mask`` holds."""
        rows = self._rows[mask]
        if rows.size == 0:
            return
        a = actions[mask]
        xs = x[mask]
        cov = self.cov[rows, a]  # (k, F, F)
        mean = self.mean[rows, a]
        sx = np.einsum("kfg,kg->kf", cov, xs)
        denom = self.noise_var[rows, a] + np.einsum("kf,kf->k", xs, sx)
        resid = rewards[mask] - np.einsum("kf,kf->k", xs, mean)
        self.mean[rows, a] = mean + sx * (resid / denom)[:, None]
        new_cov = cov - np.einsum("kf,kg->kfg", sx, sx) / denom[:, None, None]
        self.cov[rows, a] = 0.5 * (new_cov + np.swapaxes(new_cov, 1, 2))
