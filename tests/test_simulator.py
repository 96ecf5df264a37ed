"""JitaiCohort against hand-computed trajectories (docs/method.md §1), context inference, variants."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import norm

from bots_engine.config import DynamicsConfig
from bots_engine.environment.jitai import JitaiCohort, simulate_fixed_actions

# default dynamics: dh=0.1, eh=0.05, dd=0.1, ed=0.4, mu_s=0.1, rho1=50, rho2=200, rho3=0, threshold 0.99


def make_env(n: int = 1, dynamics: DynamicsConfig | None = None, length: int = 10, seed: int = 0) -> JitaiCohort:
    return JitaiCohort(dynamics or DynamicsConfig(), n, length, np.random.default_rng(seed))


def step_in_context(env: JitaiCohort, context: int, action: int):
    env.context = np.full(env.n, context, dtype=np.int64)
    return env.step(np.full(env.n, action))


def test_initial_state():
    env = make_env(3)
    assert env.context.tolist() == [0, 0, 0]
    assert env.prob1.tolist() == [0.5, 0.5, 0.5]
    assert env.inferred.tolist() == [0, 0, 0]
    np.testing.assert_array_equal(env.habituation, [0.1] * 3)
    np.testing.assert_array_equal(env.disengagement, [0.1] * 3)
    np.testing.assert_array_equal(env.steps, [0.1] * 3)
    assert env.day == 0 and env.active.all()
    # default observation C, H, D
    np.testing.assert_allclose(env.observe(), [[0.0, 0.1, 0.1]] * 3)


@pytest.mark.parametrize("context", [0, 1])
def test_no_message_branch(context):
    env = make_env()
    res = step_in_context(env, context, 0)
    assert res.habituation[0] == pytest.approx(0.09)  # 0.9 * 0.1
    assert res.disengagement[0] == pytest.approx(0.1)  # unchanged
    assert res.reward[0] == pytest.approx(0.1)
    assert res.context[0] == context
    assert not res.disengaged[0] and res.acted[0]


@pytest.mark.parametrize("context", [0, 1])
def test_generic_message_branch(context):
    env = make_env()
    res = step_in_context(env, context, 1)
    assert res.habituation[0] == pytest.approx(0.15)  # 0.1 + 0.05
    assert res.disengagement[0] == pytest.approx(0.09)  # 0.9 * 0.1
    assert res.reward[0] == pytest.approx(0.1 + 0.85 * 50)  # 42.6


@pytest.mark.parametrize("context", [0, 1])
def test_correct_tailored_branch(context):
    env = make_env()
    res = step_in_context(env, context, context + 2)
    assert res.habituation[0] == pytest.approx(0.15)
    assert res.disengagement[0] == pytest.approx(0.09)
    assert res.reward[0] == pytest.approx(0.1 + 0.85 * 200)  # 170.1


@pytest.mark.parametrize("context", [0, 1])
def test_wrong_tailored_branch(context):
    env = make_env()
    res = step_in_context(env, context, 3 - context)
    assert res.habituation[0] == pytest.approx(0.15)
    assert res.disengagement[0] == pytest.approx(0.5)  # 0.1 + 0.4
    assert res.reward[0] == pytest.approx(0.1)  # rho3 = 0
    assert env.active[0]


def test_wrong_tailored_uses_rho3():
    env = make_env(dynamics=DynamicsConfig(wrong_tailored_reward=20.0))
    res = step_in_context(env, 0, 3)
    assert res.reward[0] == pytest.approx(0.1 + 0.85 * 20)


def test_baseline_steps_use_current_context():
    dyn = DynamicsConfig(baseline_steps=(0.1, 0.7))
    env = make_env(dynamics=dyn)
    assert step_in_context(env, 1, 0).reward[0] == pytest.approx(0.7)
    assert step_in_context(env, 0, 0).reward[0] == pytest.approx(0.1)
    # h: 0.1 -> 0.09 -> 0.081, then a correct tailored message in context 1: h' = 0.131
    assert step_in_context(env, 1, 3).reward[0] == pytest.approx(0.7 + (1 - 0.131) * 200)


def test_multi_step_hand_trajectory():
    env = make_env()
    r1 = step_in_context(env, 0, 2)  # correct: h 0.15, d 0.09
    r2 = step_in_context(env, 1, 3)  # correct: h 0.20, d 0.081
    r3 = step_in_context(env, 1, 0)  # none: h 0.18, d 0.081
    r4 = step_in_context(env, 0, 1)  # generic: h 0.23, d 0.0729
    np.testing.assert_allclose([r1.habituation[0], r2.habituation[0], r3.habituation[0], r4.habituation[0]],
                               [0.15, 0.20, 0.18, 0.23])
    np.testing.assert_allclose([r1.disengagement[0], r2.disengagement[0], r3.disengagement[0], r4.disengagement[0]],
                               [0.09, 0.081, 0.081, 0.0729])
    np.testing.assert_allclose([r1.reward[0], r2.reward[0], r3.reward[0], r4.reward[0]],
                               [170.1, 0.1 + 0.8 * 200, 0.1, 0.1 + 0.77 * 50])
    assert env.day == 4
    np.testing.assert_allclose(env.steps, [0.1 + 0.77 * 50])


def test_habituation_capped_at_one():
    env = make_env()
    env.habituation = np.array([0.98])
    res = step_in_context(env, 0, 2)
    assert res.habituation[0] == 1.0
    assert res.reward[0] == pytest.approx(0.1)  # (1 - 1) * 200 = 0
    res = step_in_context(env, 0, 1)
    assert res.habituation[0] == 1.0
    assert res.reward[0] == pytest.approx(0.1)


def test_disengagement_capped_at_one():
    env = make_env()
    env.disengagement = np.array([0.7])
    res = step_in_context(env, 0, 3)
    assert res.disengagement[0] == 1.0
    assert res.disengaged[0]


def test_disengagement_termination_after_three_wrong_messages():
    env = make_env()
    rewards, ds, hs, left = [], [], [], []
    for _ in range(3):
        res = step_in_context(env, 0, 3)
        rewards.append(res.reward[0])
        ds.append(res.disengagement[0])
        hs.append(res.habituation[0])
        left.append(bool(res.disengaged[0]))
    np.testing.assert_allclose(ds, [0.5, 0.9, 1.0])
    np.testing.assert_allclose(hs, [0.15, 0.2, 0.25])
    np.testing.assert_allclose(rewards, [0.1, 0.1, 0.0])
    assert left == [False, False, True]
    assert not env.active[0]
    assert env.finished  # the only participant left

    frozen_c = env.context.copy()
    for action in (2, 0, 1):
        res = env.step(np.array([action]))
        assert res.reward[0] == 0.0
        assert not res.acted[0]
        assert not res.disengaged[0]  # left earlier, not on this step
        assert res.habituation[0] == pytest.approx(0.25)
        assert res.disengagement[0] == 1.0
    np.testing.assert_array_equal(env.context, frozen_c)
    assert env.day == 6


def test_disengagement_at_threshold_exactly():
    env = make_env(dynamics=DynamicsConfig(disengagement_threshold=0.5))
    res = step_in_context(env, 0, 3)  # d' = 0.5 >= 0.5
    assert res.disengaged[0] and res.reward[0] == 0.0


def test_disengagement_only_affects_that_participant():
    env = make_env(2)
    for _ in range(3):
        env.context = np.array([0, 0])
        res = env.step(np.array([3, 2]))
    np.testing.assert_allclose(res.reward, [0.0, 0.1 + (1 - 0.25) * 200])
    assert env.active.tolist() == [False, True]
    assert not env.finished
    res = env.step(np.array([1, 0]))
    assert res.acted.tolist() == [False, True]
    assert res.reward[0] == 0.0 and res.reward[1] == pytest.approx(0.1)


def test_finished_after_episode_length():
    env = make_env(length=3)
    for _ in range(3):
        assert not env.finished
        env.step(np.zeros(1, dtype=int))
    assert env.finished and env.active[0]


def test_action_validation():
    env = make_env(2)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.array([0, 1, 2]))
    with pytest.raises(ValueError, match="0..3"):
        env.step(np.array([0, 4]))
    with pytest.raises(ValueError, match="num_participants"):
        make_env(0)


@pytest.mark.parametrize("sigma", [0.0, 0.05, 0.1])
def test_perfect_inference_for_small_noise(sigma):
    env = make_env(20_000, DynamicsConfig(context_noise=sigma, observed_features=("C", "P", "L")), seed=1)
    for _ in range(10):
        env.step(np.zeros(env.n, dtype=int))
        np.testing.assert_array_equal(env.inferred, env.context)
        np.testing.assert_array_equal(env.prob1, env.context.astype(float))
        obs = env.observe()
        np.testing.assert_array_equal(obs[:, 0], obs[:, 2])
    assert env.context.mean() == pytest.approx(0.5, abs=0.02)


def test_noisy_inference_error_rate_sigma_2():
    n = 200_000
    env = make_env(n, DynamicsConfig(context_noise=2.0, observed_features=("P", "C", "L")), seed=7)
    env.step(np.zeros(n, dtype=int))
    error = float(np.mean(env.inferred != env.context))
    expected = norm.cdf(-0.25)  # P(x on the wrong side of 0.5) = Phi(-0.5 / 2) = 0.4013
    assert expected == pytest.approx(0.4013, abs=1e-4)
    assert error == pytest.approx(expected, abs=0.01)
    obs = env.observe()
    p1 = obs[:, 0]
    assert ((p1 >= 0.0) & (p1 <= 1.0)).all()
    np.testing.assert_array_equal(p1, env.prob1)
    np.testing.assert_array_equal(obs[:, 2], (p1 > 0.5).astype(float))
    assert 0.0 < p1.min() < 0.3 and 0.7 < p1.max() < 1.0 and p1.std() > 0.05  # genuinely uncertain
    # calibration: among participants with p1 in a bin, the frequency of c = 1 matches the mean p1
    edges = np.linspace(0.3, 0.7, 5)
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (p1 >= lo) & (p1 < hi)
        assert sel.sum() > 5000
        assert env.context[sel].mean() == pytest.approx(p1[sel].mean(), abs=0.02)


def test_noisy_posterior_formula():
    """p1 = phi((x-1)/s) / (phi(x/s) + phi((x-1)/s)); reconstruct x from the same random stream."""
    sigma, n = 0.7, 1000
    env = make_env(n, DynamicsConfig(context_noise=sigma), seed=11)
    env.step(np.zeros(n, dtype=int))
    rng = np.random.default_rng(11)
    c = (rng.random(n) < 0.5).astype(int)
    x = c + sigma * rng.standard_normal(n)
    np.testing.assert_array_equal(env.context, c)
    num = norm.pdf((x - 1) / sigma)
    expected = num / (norm.pdf(x / sigma) + num)
    np.testing.assert_allclose(env.prob1, expected, rtol=1e-10, atol=1e-12)


def _reference_step(c, h, d, a, dyn: DynamicsConfig):
    """Scalar re-implementation of the docs/method.md §1 step, for one participant."""
    correct = a == 1 or a == c + 2
    h2 = (1 - dyn.habituation_decay) * h if a == 0 else min(1.0, h + dyn.habituation_increment)
    if a == 0:
        d2 = d
    elif correct:
        d2 = (1 - dyn.disengagement_decay) * d
    else:
        d2 = min(1.0, d + dyn.disengagement_increment)
    gain = {0: 0.0, 1: dyn.generic_reward}.get(a, dyn.tailored_reward if correct else dyn.wrong_tailored_reward)
    s = dyn.baseline_steps[c] + (1 - h2) * gain
    left = d2 >= dyn.disengagement_threshold
    return h2, d2, (0.0 if left else s), left


def test_vectorised_cohort_step_matches_scalar_reference():
    n = 1000
    dyn = DynamicsConfig(baseline_steps=(0.1, 0.4), wrong_tailored_reward=5.0)
    env = make_env(n, dyn, length=50, seed=3)
    rng = np.random.default_rng(0)
    env.context = rng.integers(0, 2, n)
    env.habituation = rng.random(n)
    env.disengagement = rng.random(n)
    actions = rng.integers(0, 4, n)
    c0, h0, d0 = env.context.copy(), env.habituation.copy(), env.disengagement.copy()
    res = env.step(actions)
    for field in ("reward", "disengaged", "acted", "habituation", "disengagement", "context"):
        assert getattr(res, field).shape == (n,)
    assert env.observe().shape == (n, 3)
    ref = np.array([_reference_step(int(c0[i]), h0[i], d0[i], int(actions[i]), dyn) for i in range(n)])
    np.testing.assert_allclose(res.habituation, ref[:, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.disengagement, ref[:, 1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.reward, ref[:, 2], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(res.disengaged, ref[:, 3].astype(bool))
    np.testing.assert_array_equal(env.active, ~ref[:, 3].astype(bool))
    assert 0 < res.disengaged.sum() < n


def test_observation_layout_with_day_one_hot():
    dyn = DynamicsConfig(observed_features=("H", "T", "D", "S"), day_one_hot=True)
    env = make_env(5, dyn, length=7)
    assert env.observation_size == 4 + 7
    obs = env.observe()
    assert obs.shape == (5, 11)
    np.testing.assert_allclose(obs[0, :4], [0.1, 0.0, 0.1, 0.1])
    np.testing.assert_array_equal(obs[:, 4:], np.eye(7)[[0] * 5])
    env.step(np.full(5, 1))
    obs = env.observe()
    assert obs[0, 1] == 1.0  # day parity of day 1
    np.testing.assert_array_equal(obs[:, 4:], np.eye(7)[[1] * 5])
    np.testing.assert_allclose(obs[:, 3], env.steps)


@pytest.mark.parametrize("kind", ["uniform", "beta"])
def test_stochastic_variant_stays_in_range(kind):
    dyn = DynamicsConfig(variant="stochastic", stochastic_kind=kind, stochastic_width=0.3, step_noise_sd=10.0)
    n = 2000
    env = make_env(n, dyn, length=40, seed=5)
    rng = np.random.default_rng(1)
    all_rewards = []
    for _ in range(40):
        res = env.step(rng.integers(0, 4, n))
        assert ((env.habituation >= 0) & (env.habituation <= 1)).all()
        assert ((env.disengagement >= 0) & (env.disengagement <= 1)).all()
        assert (res.reward >= 0).all()
        assert np.isfinite(res.reward).all()
        all_rewards.append(res.reward[res.acted & ~res.disengaged])
    rewards = np.concatenate(all_rewards)
    # the noise is real: rewards are not restricted to the deterministic lattice of values
    assert np.unique(np.round(rewards, 6)).size > 1000


def test_stochastic_step_noise_moments():
    """With zero h/d noise, s' ~ Gamma with mean s' and sd sigma_s."""
    dyn = DynamicsConfig(variant="stochastic", stochastic_width=0.0, step_noise_sd=5.0)
    n = 100_000
    env = make_env(n, dyn, seed=9)
    res = step_in_context(env, 0, 2)
    np.testing.assert_allclose(res.habituation, 0.15)
    np.testing.assert_allclose(res.disengagement, 0.09)
    assert res.reward.mean() == pytest.approx(170.1, abs=0.1)
    assert res.reward.std() == pytest.approx(5.0, abs=0.1)


def test_stochastic_uniform_width_bounds():
    dyn = DynamicsConfig(variant="stochastic", stochastic_width=0.1, step_noise_sd=0.0)
    env = make_env(50_000, dyn, seed=2)
    res = step_in_context(env, 0, 2)
    assert res.habituation.min() >= 0.15 * 0.9 - 1e-12 and res.habituation.max() <= 0.15 * 1.1 + 1e-12
    assert res.habituation.mean() == pytest.approx(0.15, abs=1e-3)
    np.testing.assert_allclose(res.reward, 0.1 + (1 - res.habituation) * 200)  # no step noise with sigma_s = 0


def test_simulate_fixed_actions_stops_at_disengagement():
    seed = 4
    dyn = DynamicsConfig()
    # the context sequence does not depend on the actions: read it off a no-message run
    contexts = [r["context"] for r in simulate_fixed_actions(dyn, [0] * 6, seed=seed)]
    wrong = [3 - c for c in contexts[:3]]
    rows = simulate_fixed_actions(dyn, wrong + [1, 1, 1], seed=seed)
    assert len(rows) == 3
    assert [r["day"] for r in rows] == [0, 1, 2]
    assert [r["context"] for r in rows] == contexts[:3]
    np.testing.assert_allclose([r["disengagement_after"] for r in rows], [0.5, 0.9, 1.0])
    np.testing.assert_allclose([r["disengagement"] for r in rows], [0.1, 0.5, 0.9])
    np.testing.assert_allclose([r["reward"] for r in rows], [0.1, 0.1, 0.0])
    assert [r["disengaged"] for r in rows] == [False, False, True]


def test_simulate_fixed_actions_full_episode_and_length_check():
    rows = simulate_fixed_actions(DynamicsConfig(), [0, 0, 0, 0], seed=0)
    assert len(rows) == 4
    np.testing.assert_allclose([r["habituation_after"] for r in rows], [0.09, 0.081, 0.0729, 0.06561])
    assert sum(r["reward"] for r in rows) == pytest.approx(0.4)
    assert len(simulate_fixed_actions(DynamicsConfig(), [0] * 5, episode_length=2)) == 2
    with pytest.raises(ValueError, match="need 5 actions, got 3"):
        simulate_fixed_actions(DynamicsConfig(), [0, 0, 0], episode_length=5)
