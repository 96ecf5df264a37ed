"""The reported interval of a recommendation: why the GP's own band fails, and that the reported one covers."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bots_engine.config import GPConfig
from bots_engine.optimisation.gp import fit_gp, posterior_mean_sd, snapshot
from bots_engine.optimisation.interval import neighbour_noise_variance, recommendation_interval


def _truth(x: np.ndarray) -> np.ndarray:
    """A smooth 'mean return' over a 3-d cube, peaked inside, on the scale of the JITAI returns."""
    return 2600.0 + 500.0 * np.exp(-8.0 * ((x - np.array([0.7, 0.4, 0.6])) ** 2).sum(axis=1)) - 300.0 * x[:, 0]


def _data(n: int, seed: int, noise: float = 180.0):
    rng = np.random.default_rng(seed)
    x = rng.random((n, 3))
    return x, _truth(x) + noise * rng.standard_normal(n)


def test_neighbour_estimate_of_the_noise():
    x = np.repeat(np.random.default_rng(0).random((2000, 2)), 2, axis=0)  # every point twice: pure noise differences
    y = 5.0 + 3.0 * np.random.default_rng(1).standard_normal(4000)
    assert neighbour_noise_variance(x, y) == pytest.approx(9.0, rel=0.1)


def test_the_methods_gp_collapses_its_noise_at_ten_points():
    """The cause of the '±2' intervals: at 10 noisy points the paper's GP fits no noise and interpolates."""
    x, y = _data(10, seed=3)
    torch.manual_seed(0)
    snap = snapshot(fit_gp(x, y, GPConfig()), x, y)
    assert snap.noise_variance < 1e-3
    _, sd = posterior_mean_sd(fit_gp(x, y, GPConfig()), x)
    assert sd.max() < 20.0  # a few steps at the evaluated points, against a noise sd of 180
    iv = recommendation_interval(x, y, int(np.argmax(y)), GPConfig(), seed=0)
    assert iv.noise_sd > 60.0 and iv.upper - iv.lower > 200.0


def test_interval_covers_the_mean_return_at_the_recommended_parameters():
    """Simulated studies (default dynamics, R4 B10, cheap acquisition): the reported 95% interval covers the mean
    return at the recommended parameters - measured on 400 fresh participants - far more often than the GP's band."""
    from bots_engine.config import StudyConfig
    from bots_engine.study.core import Study, round_seed
    from bots_engine.study.episode import run_cohort
    from bots_engine.study.simulated import simulated_rounds

    cheap = dict(mc_samples=64, num_restarts=2, raw_samples=64, max_iterations=30)
    covered, band = [], []
    for seed in range(500, 530):
        cfg = StudyConfig().with_overrides(schedule={"batch_sizes": "R4B10"}, optimiser=cheap, seed=seed)
        study = Study(cfg)
        for _ in simulated_rounds(study):
            pass
        rec = study.recommend()
        iv = study.recommendation_interval(rec)
        rng = np.random.default_rng(round_seed(seed, 0, 7_000_000, 1))
        fresh = run_cohort(cfg.dynamics, cfg.schedule.episode_length, rng, prior=rec.prior,
                           beta=np.repeat(rec.beta[None], 400, 0), noise_sd=np.repeat(rec.noise_sd[None], 400, 0)).returns
        truth = float(fresh.mean())
        covered.append(iv.lower <= truth <= iv.upper)
        band.append(abs(rec.gp_mean - truth) <= 1.96 * rec.gp_sd)
        inside = np.mean((fresh >= iv.new_lower) & (fresh <= iv.new_upper))
        assert inside >= 0.85, inside  # a new participant's interval holds most single returns
    assert np.mean(covered) >= 0.85, np.mean(covered)
    assert np.mean(band) < np.mean(covered)


def test_interval_is_reproducible_and_needs_data():
    x, y = _data(20, seed=5)
    a = recommendation_interval(x, y, 3, GPConfig(), seed=11)
    assert a == recommendation_interval(x, y, 3, GPConfig(), seed=11)
    assert recommendation_interval(x[:2], y[:2], 0, GPConfig(), seed=0) is None
    assert recommendation_interval(x, np.full(20, 7.0), 0, GPConfig(), seed=0) is None
