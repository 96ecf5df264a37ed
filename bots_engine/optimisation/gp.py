"""The GP surrogate of the expected xTS return (docs/method.md §4).

Inputs live on the unit cube; outputs are standardised over all observed returns (BoTorch's
``Standardize`` outcome transform). Matérn 5/2 kernel with ARD lengthscales, the paper's
hyper-priors - Gamma(3.0, 6.0) on lengthscales, Gamma(2.0, 0.15) on the output scale - and a
Gaussian likelihood whose noise starts at sd 0.7 (standardised units) and is learned, so the model
stays noise-aware. Refit by marginal-likelihood maximisation every round.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import cast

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
    # the fitted constant of the GP's mean function (standardised units); None in snapshots written before it was
    # kept - :func:`gp_from_snapshot` then uses its generalised-least-squares value given the other hyperparameters
    mean_constant: float | None = None

    def to_dict(self) -> dict:
        out = {"train_x": self.train_x.tolist(), "train_y": self.train_y.tolist(),
               "lengthscales": self.lengthscales.tolist(), "outputscale": self.outputscale,
               "noise_variance": self.noise_variance, "y_mean": self.y_mean, "y_std": self.y_std}
        if self.mean_constant is not None:
            out["mean_constant"] = self.mean_constant
        return out


NOISE_FLOOR = 1e-6  # the paper's lower bound on the likelihood noise variance (standardised units)


def _build_gp(train_x: np.ndarray, train_y: np.ndarray, gp: GPConfig, noise_floor: float = NOISE_FLOOR,
              noise_prior: tuple[float, float] | None = None) -> SingleTaskGP:
    """The paper's (unfitted) GP on unit-cube inputs ``(n, d)`` and raw returns ``(n,)``.

    ``noise_floor`` bounds the noise variance (standardised units) from below: the paper's 1e-6 for
    the methods; the reported interval of a recommendation uses a data-driven floor
    (:mod:`.interval`). ``noise_prior`` (Gamma concentration, rate) regularises the noise variance
    (the budget-aware method; the paper's GP has none).
    """
    X = torch.as_tensor(train_x, dtype=DTYPE)
    Y = torch.as_tensor(np.asarray(train_y, dtype=float).reshape(-1, 1), dtype=DTYPE)
    d = X.shape[-1]
    likelihood = GaussianLikelihood(noise_constraint=GreaterThan(noise_floor),
                                    noise_prior=None if noise_prior is None else GammaPrior(*noise_prior))
    likelihood.noise = max(gp.noise_init_sd**2, 1.01 * noise_floor)
    covar = ScaleKernel(
        MaternKernel(nu=2.5, ard_num_dims=d, lengthscale_prior=GammaPrior(*gp.lengthscale_prior)),
        outputscale_prior=GammaPrior(*gp.outputscale_prior),
    )
    return SingleTaskGP(X, Y, likelihood=likelihood, covar_module=covar, outcome_transform=Standardize(m=1))


def fit_gp(train_x: np.ndarray, train_y: np.ndarray, gp: GPConfig, noise_floor: float = NOISE_FLOOR,
           noise_prior: tuple[float, float] | None = None) -> SingleTaskGP:
    """Fit the paper's GP to unit-cube inputs ``(n, d)`` and raw returns ``(n,)`` (noise variance >= ``noise_floor``).

    ``noise_prior``: an optional Gamma prior on the noise variance (see :func:`_build_gp`).
    """
    model = _build_gp(train_x, train_y, gp, noise_floor, noise_prior)
    mll = ExactMarginalLogLikelihood(model.likelihood, model)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fit_gpytorch_mll(mll)
    model.eval()
    return model


def snapshot(model: SingleTaskGP, train_x: np.ndarray, train_y: np.ndarray) -> GPSnapshot:
    kernel = model.covar_module
    tf = cast(Standardize, model.outcome_transform)  # fit_gp always standardises the outcomes
    return GPSnapshot(
        train_x=np.asarray(train_x, dtype=float), train_y=np.asarray(train_y, dtype=float),
        lengthscales=kernel.base_kernel.lengthscale.detach().numpy().reshape(-1).copy(),
        outputscale=float(kernel.outputscale.detach()),
        noise_variance=float(model.likelihood.noise.detach().reshape(-1)[0]),
        y_mean=float(tf.means.detach().reshape(-1)[0]), y_std=float(tf.stdvs.detach().reshape(-1)[0]),
        mean_constant=float(model.mean_module.constant.detach().reshape(-1)[0]),
    )


def gp_from_snapshot(snap: GPSnapshot, gp: GPConfig | None = None) -> SingleTaskGP:
    """The GP of a :class:`GPSnapshot` with its fitted hyperparameters, without refitting (eval mode).

    Built exactly as :func:`fit_gp` builds the model - same kernel, likelihood and ``Standardize``
    outcome transform, whose mean and sd are recomputed from the same ``train_y`` - and then given
    the snapshot's lengthscales, output scale, noise and mean constant, so its posterior equals the
    posterior of the model the snapshot was taken from (to floating-point rounding). The
    hyper-priors (``gp``, default the paper's) do not enter the posterior. For a snapshot without
    ``mean_constant`` the constant is set to its generalised-least-squares value given the other
    hyperparameters - where the marginal-likelihood fit puts it at convergence.
    """
    model = _build_gp(snap.train_x, snap.train_y, GPConfig() if gp is None else gp)
    d = snap.train_x.shape[-1]
    with torch.no_grad():
        model.covar_module.base_kernel.lengthscale = torch.as_tensor(snap.lengthscales, dtype=DTYPE).reshape(1, d)
        model.covar_module.outputscale = torch.as_tensor(float(snap.outputscale), dtype=DTYPE)
        model.likelihood.noise = torch.as_tensor([float(snap.noise_variance)], dtype=DTYPE)
        constant = snap.mean_constant
        if constant is None:
            X = torch.as_tensor(snap.train_x, dtype=DTYPE)
            y = model.train_targets.reshape(-1, 1)  # standardised returns
            K = model.covar_module(X).to_dense() + float(snap.noise_variance) * torch.eye(X.shape[0], dtype=DTYPE)
            ones = torch.ones_like(y)
            k_inv = torch.linalg.solve(K, torch.cat([ones, y], dim=1))
            constant = float((ones.T @ k_inv[:, 1:]) / (ones.T @ k_inv[:, :1]))
        model.mean_module.constant = torch.as_tensor(float(constant), dtype=DTYPE)
    model.eval()
    return model


def posterior_mean_sd(model: SingleTaskGP, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """GP posterior mean and sd of the *latent* expected return at ``x (n, d)``, original units."""
    with torch.no_grad():
        post = model.posterior(torch.as_tensor(np.atleast_2d(x), dtype=DTYPE))
        return post.mean.numpy().reshape(-1), post.variance.clamp_min(0).sqrt().numpy().reshape(-1)
