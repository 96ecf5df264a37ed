"""The GP surrogate, the cached posterior and the cached qEI against BoTorch."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from botorch.acquisition import qExpectedImprovement
from botorch.sampling import SobolQMCNormalSampler

from bots_engine.config import GPConfig
from bots_engine.optimisation.fast_qei import CachedGPPosterior, CachedQExpectedImprovement
from bots_engine.optimisation.gp import DTYPE, fit_gp, posterior_mean_sd, snapshot


def _data(n=24, d=3, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.random((n, d))
    Y = 1500 + 800 * np.sin(3 * X[:, 0]) - 300 * (X[:, 1] - 0.5) ** 2 + rng.normal(0, 30, n)
    return X, Y


@pytest.fixture(scope="module")
def fitted():
    torch.manual_seed(0)
    X, Y = _data()
    return X, Y, fit_gp(X, Y, GPConfig())


def test_outcome_transform_standardises(fitted):
    X, Y, model = fitted
    tf = model.outcome_transform
    assert float(tf.means.reshape(-1)[0]) == pytest.approx(Y.mean(), rel=1e-10)
    assert float(tf.stdvs.reshape(-1)[0]) == pytest.approx(Y.std(ddof=1), rel=1e-8)
    targets = model.train_targets.detach().numpy()
    assert targets.mean() == pytest.approx(0.0, abs=1e-10)
    assert targets.std(ddof=1) == pytest.approx(1.0, abs=1e-8)


def test_hyper_priors_and_kernel(fitted):
    X, _, model = fitted
    base = model.covar_module.base_kernel
    assert type(base).__name__ == "MaternKernel" and base.nu == 2.5
    assert base.lengthscale.shape[-1] == X.shape[1]  # ARD
    lp, op = base.lengthscale_prior, model.covar_module.outputscale_prior
    assert float(lp.concentration) == 3.0 and float(lp.rate) == 6.0
    assert float(op.concentration) == 2.0 and float(op.rate) == pytest.approx(0.15)
    assert model.train_inputs[0].dtype == DTYPE


def test_noise_is_learned_and_custom_priors_used():
    X, Y = _data(seed=1)
    cfg = GPConfig(lengthscale_prior=(2.0, 4.0), outputscale_prior=(3.0, 0.5), noise_init_sd=0.3)
    model = fit_gp(X, Y, cfg)
    assert float(model.covar_module.base_kernel.lengthscale_prior.concentration) == 2.0
    assert float(model.covar_module.outputscale_prior.rate) == 0.5
    noise = float(model.likelihood.noise.detach().reshape(-1)[0])
    assert 1e-6 <= noise < 1.0 and noise != pytest.approx(0.09)  # fitted, not left at its initial value


def test_posterior_mean_tracks_training_data(fitted):
    X, Y, model = fitted
    mean, sd = posterior_mean_sd(model, X)
    assert mean.shape == (len(Y),) and sd.shape == (len(Y),)
    assert np.corrcoef(mean, Y)[0, 1] > 0.95
    assert (sd > 0).all() and (sd < Y.std()).all()
    snap = snapshot(model, X, Y)
    assert snap.lengthscales.shape == (3,)
    assert snap.y_mean == pytest.approx(Y.mean())
    assert set(snap.to_dict()) == {"train_x", "train_y", "lengthscales", "outputscale", "noise_variance", "y_mean", "y_std",
                                   "mean_constant"}


def test_cached_posterior_equals_botorch_posterior(fitted):
    _, _, model = fitted
    cache = CachedGPPosterior(model)
    Xq = torch.rand(5, 4, 3, dtype=DTYPE, generator=torch.Generator().manual_seed(1))
    mean, cov = cache.mean_cov(Xq)
    assert mean.shape == (5, 4) and cov.shape == (5, 4, 4)
    with torch.no_grad():
        post = model.posterior(Xq)
        ref_mean = post.mean.squeeze(-1)
        ref_cov = post.mvn.covariance_matrix
    torch.testing.assert_close(mean, ref_mean, rtol=1e-6, atol=1e-6 * float(ref_mean.abs().max()))
    torch.testing.assert_close(cov, ref_cov, rtol=1e-5, atol=1e-6 * float(ref_cov.abs().max()))


def test_cached_qei_agrees_with_botorch(fitted):
    _, Y, model = fitted
    q = 3
    best_f = float(np.quantile(Y, 0.75))
    ours = CachedQExpectedImprovement(model, best_f=best_f, q=q, mc_samples=4096, seed=0)
    sampler = SobolQMCNormalSampler(sample_shape=torch.Size([4096]), seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # BoTorch's advice to use the log variant
        ref = qExpectedImprovement(model, best_f=best_f, sampler=sampler)
    Xq = torch.rand(8, q, 3, dtype=DTYPE, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        a = ours(Xq)
        b = ref(Xq)
    assert a.shape == (8,) and b.shape == (8,)
    assert (b > 1.0).all()  # non-trivial improvements, so the relative comparison means something
    # same Sobol base samples on both sides: agreement is far tighter than the 2% MC budget
    np.testing.assert_allclose(a.numpy(), b.numpy(), rtol=1e-3)


def test_cached_qei_handles_coincident_points(fitted):
    _, Y, model = fitted
    acq = CachedQExpectedImprovement(model, best_f=float(Y.max()), q=2, mc_samples=64)
    x = torch.full((1, 2, 3), 0.3, dtype=DTYPE)  # two identical batch points: singular covariance
    val = acq(x)
    assert torch.isfinite(val).all() and float(val) >= 0.0
    single = CachedQExpectedImprovement(model, best_f=float(Y.max()), q=1, mc_samples=4096)(x[:, :1])
    assert float(val) == pytest.approx(float(single), rel=0.1, abs=1.0)
