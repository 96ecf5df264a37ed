"""xTS: rank-one updates against closed-form BLR, chosen-action probability, biases, TS return level."""

from __future__ import annotations

import numpy as np
import pytest

from bots_engine.config import DynamicsConfig, StudyConfig
from bots_engine.policy.thompson import GaussianPrior, ThompsonCohort, argmax_probability, fit_linear_prior
from bots_engine.study.core import RoundOutcome, Study
from bots_engine.study.episode import run_cohort


def _random_prior(rng, A, F):
    mean = rng.normal(size=(A, F))
    cov = np.empty((A, F, F))
    for a in range(A):
        m = rng.normal(size=(F, F))
        cov[a] = m @ m.T + F * np.eye(F)
    return GaussianPrior(mean, cov)


def test_broad_prior_shape():
    p = GaussianPrior.broad(4, 5, mean=1.5, variance=100.0)
    assert p.mean.shape == (4, 5) and p.cov.shape == (4, 5, 5)
    np.testing.assert_array_equal(p.mean, 1.5)
    np.testing.assert_array_equal(p.cov[2], 100.0 * np.eye(5))
    assert p.num_actions == 4 and p.num_features == 5
    q = GaussianPrior.from_dict(p.to_dict())
    np.testing.assert_array_equal(q.mean, p.mean)
    np.testing.assert_array_equal(q.cov, p.cov)


@pytest.mark.parametrize("broad", [True, False])
def test_rank_one_update_equals_closed_form_blr(broad):
    rng = np.random.default_rng(0)
    N, A, F, T = 3, 4, 4, 30
    prior = GaussianPrior.broad(A, F) if broad else _random_prior(rng, A, F)
    noise = 2.5
    ts = ThompsonCohort(prior, np.zeros((N, A)), np.full((N, A), noise))
    xs = np.concatenate([np.ones((T, N, 1)), rng.normal(size=(T, N, F - 1))], axis=2)
    acts = rng.integers(0, A, size=(T, N))
    rews = rng.normal(10, 5, size=(T, N))
    for t in range(T):
        ts.update(xs[t], acts[t], rews[t], np.ones(N, dtype=bool))
    for n in range(N):
        ref = fit_linear_prior(xs[:, n], acts[:, n], rews[:, n], prior, noise)
        np.testing.assert_allclose(ts.mean[n], ref.mean, rtol=1e-8, atol=1e-8)
        np.testing.assert_allclose(ts.cov[n], ref.cov, rtol=1e-8, atol=1e-8)
    # every arm was actually updated (the test is not vacuous)
    for a in range(A):
        assert not np.allclose(ts.cov[0, a], prior.cov[a])


def test_rank_one_update_per_arm_noise_and_mask():
    rng = np.random.default_rng(1)
    N, A, F, T = 4, 4, 3, 30
    prior = _random_prior(rng, A, F)
    noise = np.array([0.5, 3.0, 10.0, 40.0])
    ts = ThompsonCohort(prior, np.zeros((N, A)), np.tile(noise, (N, 1)))
    xs = np.concatenate([np.ones((T, N, 1)), rng.normal(size=(T, N, F - 1))], axis=2)
    acts = rng.integers(0, A, size=(T, N))
    rews = rng.normal(0, 20, size=(T, N))
    mask = np.ones(N, dtype=bool)
    mask[3] = False  # participant 3 never learns
    for t in range(T):
        ts.update(xs[t], acts[t], rews[t], mask)
    for n in range(3):
        for a in range(A):
            ref = fit_linear_prior(xs[:, n], acts[:, n], rews[:, n], prior, noise[a])
            np.testing.assert_allclose(ts.mean[n, a], ref.mean[a], rtol=1e-8, atol=1e-8)
            np.testing.assert_allclose(ts.cov[n, a], ref.cov[a], rtol=1e-8, atol=1e-8)
    np.testing.assert_array_equal(ts.mean[3], prior.mean)
    np.testing.assert_array_equal(ts.cov[3], prior.cov)


def test_fit_linear_prior_without_data_returns_base():
    prior = GaussianPrior.broad(4, 3)
    out = fit_linear_prior(np.zeros((0, 3)), np.zeros(0, dtype=int), np.zeros(0), prior, 25.0)
    np.testing.assert_allclose(out.mean, prior.mean)
    np.testing.assert_allclose(out.cov, prior.cov)


def test_argmax_probability_matches_monte_carlo():
    rng = np.random.default_rng(2)
    N, A, S = 6, 4, 200_000
    means = rng.normal(0, 3, size=(N, A))
    sds = rng.uniform(0.5, 4.0, size=(N, A))
    draws = means[:, None, :] + sds[:, None, :] * rng.standard_normal((N, S, A))
    winners = draws.argmax(axis=2)
    total = np.zeros(N)
    for a in range(A):
        chosen = np.full(N, a)
        p = argmax_probability(means, sds, chosen)
        mc = (winners == a).mean(axis=1)
        np.testing.assert_allclose(p, mc, atol=0.01)
        total += p
    np.testing.assert_allclose(total, 1.0, atol=1e-3)  # 64-node Gauss-Hermite


def test_argmax_probability_two_arms_closed_form():
    from scipy.stats import norm

    means = np.array([[1.0, 0.0], [0.0, 2.0]])
    sds = np.array([[1.0, 2.0], [0.5, 0.5]])
    p = argmax_probability(means, sds, np.array([0, 1]))
    expected = [norm.cdf(1.0 / np.sqrt(5.0)), norm.cdf(2.0 / np.sqrt(0.5))]
    np.testing.assert_allclose(p, expected, atol=1e-6)


def test_act_probabilities_match_sampled_frequencies():
    prior = GaussianPrior.broad(4, 2, variance=4.0)
    n = 100_000
    beta = np.tile([0.0, 1.0, -1.0, 0.5], (n, 1))
    ts = ThompsonCohort(prior, beta, np.full((n, 4), 1.0))
    x = np.tile([1.0, 0.5], (n, 1))
    actions, probs = ts.act(x, np.random.default_rng(3))
    assert actions.shape == (n,) and probs.shape == (n,)
    freq = np.bincount(actions, minlength=4) / n
    for a in range(4):
        assert probs[actions == a][0] == pytest.approx(freq[a], abs=0.01)


def test_beta_zero_is_forced():
    prior = GaussianPrior.broad(4, 2)
    ts = ThompsonCohort(prior, np.full((2, 4), -5.0), np.full((2, 4), 1.0))
    np.testing.assert_array_equal(ts.beta, [[0.0, -5.0, -5.0, -5.0]] * 2)


def test_large_negative_biases_never_send_messages():
    dyn = DynamicsConfig()
    n = 50
    beta = np.tile([0.0, -1e4, -1e4, -1e4], (n, 1))
    prior = GaussianPrior.broad(4, 4)
    traj = run_cohort(dyn, 50, np.random.default_rng(4), prior=prior, beta=beta, noise_sd=np.full((n, 4), 25.0))
    assert traj.present.all()
    np.testing.assert_array_equal(traj.actions, 0)
    np.testing.assert_allclose(traj.probabilities, 1.0)
    np.testing.assert_allclose(traj.returns, 50 * 0.1)
    np.testing.assert_array_equal(traj.action_counts(), [n * 50, 0, 0, 0])


def test_standard_ts_with_mrt_prior_returns_about_1535():
    cfg = StudyConfig()
    rng = np.random.default_rng(5)
    study = Study(cfg.with_overrides(optimiser={"method": "ts-fixed"}))
    mrt_prop = study.ask()
    assert mrt_prop.phase == "mrt" and mrt_prop.size == 10
    mrt = run_cohort(cfg.dynamics, 50, rng, action_probabilities=mrt_prop.action_probabilities, num_participants=10)
    study.tell(RoundOutcome.from_trajectory(mrt))
    prop = study.ask()
    n = 60
    traj = run_cohort(cfg.dynamics, 50, rng, prior=prop.prior, beta=np.zeros((n, 4)), noise_sd=np.full((n, 4), 25.0))
    assert traj.returns.shape == (n,)
    assert traj.returns.mean() == pytest.approx(1535.0, abs=60.0)
    # the myopic sampler mostly sends tailored messages
    counts = traj.action_counts()
    assert counts[2] + counts[3] > 0.8 * counts.sum()
