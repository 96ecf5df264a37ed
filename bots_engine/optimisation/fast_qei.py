"""Batch expected improvement on a fitted GP with its training-side algebra cached.

BoTorch's ``qExpectedImprovement`` recomputes the GP posterior through GPyTorch's lazy-tensor
machinery at every optimiser step; with ~100 training points and a 10-point batch that overhead
dominates a BO round. :class:`CachedQExpectedImprovement` is the same estimator - quasi-MC
``E[max_j max(Y_j - best_f, 0)]`` over the joint posterior of the batch, original units - on the
same fitted :class:`~botorch.models.SingleTaskGP` (Matérn 5/2 ARD, scale kernel, constant mean,
Gaussian noise, ``Standardize`` outcome transform). The Cholesky factor of the training covariance
and the weight vector are computed once; each evaluation is a handful of dense tensor operations.
A test checks its values against BoTorch's ``qExpectedImprovement`` with the same base samples.
"""

from __future__ import annotations

import math
from typing import cast

import torch
from botorch.acquisition import AcquisitionFunction
from botorch.models import SingleTaskGP
from botorch.models.transforms.outcome import Standardize
from torch.quasirandom import SobolEngine

from .gp import DTYPE

_SQRT5 = math.sqrt(5.0)


class CachedGPPosterior:
    """Posterior mean and covariance of the latent function of a fitted SingleTaskGP, original units."""

    def __init__(self, model: SingleTaskGP):
        kernel = model.covar_module
        self.lengthscale = kernel.base_kernel.lengthscale.detach().reshape(1, -1).to(DTYPE)
        self.outputscale = kernel.outputscale.detach().to(DTYPE)
        self.noise = model.likelihood.noise.detach().reshape(-1)[0].to(DTYPE)
        self.constant = model.mean_module.constant.detach().reshape(()).to(DTYPE)
        tf = cast(Standardize, model.outcome_transform)  # fit_gp always standardises the outcomes
        self.y_mean = tf.means.detach().reshape(()).to(DTYPE)
        self.y_std = tf.stdvs.detach().reshape(()).to(DTYPE)
        self.train_x = model.train_inputs[0].detach().to(DTYPE)
        y = model.train_targets.detach().to(DTYPE)  # standardised
        n = self.train_x.shape[0]
        k = self._kernel(self.train_x, self.train_x) + self.noise * torch.eye(n, dtype=DTYPE)
        self.chol = torch.linalg.cholesky(k)
        self.alpha = torch.cholesky_solve((y - self.constant).unsqueeze(-1), self.chol).squeeze(-1)

    def _kernel(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        a, b = a / self.lengthscale, b / self.lengthscale
        sq = (a.unsqueeze(-2) - b.unsqueeze(-3)).pow(2).sum(-1)
        r = torch.sqrt(sq.clamp_min(1e-30))
        return self.outputscale * (1.0 + _SQRT5 * r + (5.0 / 3.0) * sq) * torch.exp(-_SQRT5 * r)

    def mean_cov(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``x (..., q, d)`` -> mean ``(..., q)`` and covariance ``(..., q, q)`` in original units."""
        kxs = self._kernel(x, self.train_x)  # (..., q, n)
        mean = self.constant + kxs @ self.alpha
        v = torch.linalg.solve_triangular(self.chol, kxs.transpose(-1, -2), upper=False)  # (..., n, q)
        cov = self._kernel(x, x) - v.transpose(-1, -2) @ v
        return self.y_mean + self.y_std * mean, self.y_std**2 * cov


def sobol_normal(q: int, mc_samples: int, seed: int) -> torch.Tensor:
    """Quasi-MC standard-normal base samples ``(mc_samples, q)``: scrambled Sobol points through the normal icdf."""
    normal = SobolEngine(q, scramble=True, seed=seed).draw(mc_samples).to(DTYPE)
    normal = normal.clamp(1e-9, 1 - 1e-9)
    return torch.distributions.Normal(0.0, 1.0).icdf(normal)


class CachedQExpectedImprovement(AcquisitionFunction):
    """Quasi-MC qEI on a :class:`CachedGPPosterior`; ``forward(X (b, q, d)) -> (b,)``."""

    base_samples: torch.Tensor  # a registered buffer (S, q)

    def __init__(self, model: SingleTaskGP, best_f: float, q: int, mc_samples: int = 128, seed: int = 0):
        super().__init__(model=model)
        self.posterior_cache = CachedGPPosterior(model)
        self.best_f = float(best_f)
        self.register_buffer("base_samples", sobol_normal(q, mc_samples, seed))  # (S, q)

    def forward(self, X: torch.Tensor) -> torch.Tensor:
        mean, cov = self.posterior_cache.mean_cov(X.to(DTYPE))
        q = cov.shape[-1]
        chol = _batch_cholesky(cov)
        z = self.base_samples[:, :q]
        samples = mean.unsqueeze(-2) + z @ chol.transpose(-1, -2)  # (b, S, q)
        return (samples - self.best_f).clamp_min(0.0).max(dim=-1).values.mean(dim=-1)


class CachedQUpperConfidenceBound(AcquisitionFunction):
    """Quasi-MC qUCB on a :class:`CachedGPPosterior` (BoTorch's ``qUpperConfidenceBound`` estimator), original units.

    ``E[max_j (mu_j + sqrt(beta * pi / 2) * |Y_j - mu_j|)]`` over the joint posterior of the batch;
    ``forward(X (b, q, d)) -> (b,)``.
    """

    base_samples: torch.Tensor  # a registered buffer (S, q)

    def __init__(self, model: SingleTaskGP, beta: float, q: int, mc_samples: int = 128, seed: int = 0):
        super().__init__(model=model)
        self.posterior_cache = CachedGPPosterior(model)
        self.beta_prime = math.sqrt(float(beta) * math.pi / 2.0)
        self.register_buffer("base_samples", sobol_normal(q, mc_samples, seed))  # (S, q)

    def forward(self, X: torch.Tensor) -> torch.Tensor:
        mean, cov = self.posterior_cache.mean_cov(X.to(DTYPE))
        q = cov.shape[-1]
        samples = mean.unsqueeze(-2) + self.base_samples[:, :q] @ _batch_cholesky(cov).transpose(-1, -2)  # (b, S, q)
        ucb = mean.unsqueeze(-2) + self.beta_prime * (samples - mean.unsqueeze(-2)).abs()
        return ucb.max(dim=-1).values.mean(dim=-1)


def _batch_cholesky(cov: torch.Tensor) -> torch.Tensor:
    """The Cholesky factor of a batch's posterior covariance, with the least jitter that makes it one."""
    q = cov.shape[-1]
    scale = cov.diagonal(dim1=-2, dim2=-1).mean(-1).clamp_min(1e-12)[..., None, None]
    eye = torch.eye(q, dtype=DTYPE)
    for jitter in (1e-8, 1e-6, 1e-4, 1e-2):  # coincident batch points make cov singular
        chol, info = torch.linalg.cholesky_ex(cov + jitter * scale * eye)
        if not bool(info.any()):
            break
    return chol
