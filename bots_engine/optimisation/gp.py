"""The GP surrogate of the expected xTS return (SPEC section 4).

Inputs live on the unit cube; outputs are standardised over all observed returns (BoTorch's
``Standardize`` outcome transform). Matérn 5/2 kernel with ARD lengthscales, the paper's
hyper-priors - Gamma(3.0, 6.0) on lengthscales, Gamma(2.0, 0.15) on the output scale - and a
Gaussian likelihood whose noise starts at sd 0.7 (standardised units) and is learned, so the model
stays noise-aware. Refit by marginal-likelihood maximisation every round.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import torch
from botorch.fit import fit_gpytorch_mll
from botorch.models import SingleTaskGP
from botorch.models.transforms.outcome import Standardize
from gpytorch.constraints import GreaterThan
from gpytorch.kernels import MaternKernel, ScaleKernel
from gpytorch.likelihoods import GaussianLikelihood
from gpytorch.mlls import ExactMarginalLogLikelihood
from gpytorch.priors import GammaPrior

from ..config import GPConfig

DTYPE = torch.float64


@dataclass
class GPSnapshot:
    """What the dashboard and the store need of a fitted GP."""

    train_x: np.ndarray  # unit cube, (n, d)
    train_y: np.ndarray  # raw returns, (n,)
    lengthscales: np.ndarray  # (d,)
    outputscale: float
    noise_variance: float  # standardised units
    y_mean: float
    y_std: float

    def to_dict(self) -> dict:
        return {"train_x": self.train_x.tolist(), "train_y": self.train_y.tolist(),
                "lengthscales": self.lengthscales.tolist(), "outputscale": self.outputscale,
                "noise_variance": self.noise_variance, "y_mean": self.y_mean, "y_std": self.y_std}


def fit_gp(train_x: np.ndarray, train_y: np.ndarray, gp: GPConfig) -> SingleTaskGP:
    """Fit the paper's GP to unit-cube inputs ``(n, d)`` and raw returns ``(n,)``."""
    X = torch.as_tensor(train_x, dtype=DTYPE)
    Y = torch.as_tensor(np.asarray(train_y, dtype=float).reshape(-1, 1), dtype=DTYPE)
    d = X.shape[-1]
    likelihood = GaussianLikelihood(noise_constraint=GreaterThan(1e-6))
    likelihood.noise = gp.noise_init_sd**2
    covar = ScaleKernel(
        MaternKernel(nu=2.5, ard_num_dims=d, lengthscale_prior=GammaPrior(*gp.lengthscale_prior)),
        outputscale_prior=GammaPrior(*gp.outputscale_prior),
    )
    model = SingleTaskGP(X, Y, likelihood=likelihood, covar_module=covar, outcome_transform=Standardize(m=1))
    mll = ExactMarginalLogLikelihood(model.likelihood, model)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fit_gpytorch_mll(mll)
    model.eval()
    return model


def snapshot(model: SingleTaskGP, train_x: np.ndarray, train_y: np.ndarray) -> GPSnapshot:
    kernel = model.covar_module
    tf = model.outcome_transform
    return GPSnapshot(
        train_x=np.asarray(train_x, dtype=float), train_y=np.asarray(train_y, dtype=float),
        lengthscales=kernel.base_kernel.lengthscale.detach().numpy().reshape(-1).copy(),
        outputscale=float(kernel.outputscale.detach()),
        noise_variance=float(model.likelihood.noise.detach().reshape(-1)[0]),
        y_mean=float(tf.means.detach().reshape(-1)[0]), y_std=float(tf.stdvs.detach().reshape(-1)[0]),
    )


def posterior_mean_sd(model: SingleTaskGP, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """GP posterior mean and sd of the *latent* expected return at ``x (n, d)``, original units."""
    with torch.no_grad():
        post = model.posterior(torch.as_tensor(np.atleast_2d(x), dtype=DTYPE))
        return post.mean.numpy().reshape(-1), post.variance.clamp_min(0).sqrt().numpy().reshape(-1)
