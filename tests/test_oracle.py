"""The exact optimum (docs/method.md §6) against independent brute force."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from bots_engine.config import DynamicsConfig
from bots_engine.environment.jitai import JitaiCohort
from bots_engine.environment.oracle import best_threshold_policy, optimal_return, oracle


def _simulate_patterns(dyn: DynamicsConfig, options: np.ndarray, seed: int = 0) -> np.ndarray:
    """Return of every row of ``options (n, L)``; option 0 none, 1 generic, 2 correct tailored, 3 wrong tailored.

    Runs the simulator with the true context known and (sigma <= 0.1) perfect inference.
    """
    n, L = options.shape
    env = JitaiCohort(dyn, n, L, np.random.default_rng(seed))
    total = np.zeros(n)
    for t in range(L):
        o = options[:, t]
        c = env.context
        actions = np.select([o == 0, o == 1, o == 2], [0, 1, c + 2], 3 - c)
        total += env.step(actions).reward
    return total


def _all_sequences(num_options: int, length: int) -> np.ndarray:
    return np.array(list(itertools.product(range(num_options), repeat=length)), dtype=np.int64)


def test_optimum_12_days_equals_brute_force_over_message_sequences():
    dyn = DynamicsConfig()
    seqs = _all_sequences(2, 12) * 2  # 0 none, 2 correct tailored: 4096 sequences
    assert seqs.shape == (4096, 12)
    returns = _simulate_patterns(dyn, seqs)
    assert optimal_return(dyn, 12) == pytest.approx(returns.max(), rel=1e-12)
    # and the formula gives the same brute-force maximum
    best = -np.inf
    for row in seqs[:, :] // 2:
        h, r = 0.1, 0.0
        for m in row:
            h = min(1.0, h + 0.05) if m else 0.9 * h
            r += 0.1 + (m * (1 - h) * 200.0)
        best = max(best, r)
    assert returns.max() == pytest.approx(best, rel=1e-12)


def test_optimum_8_days_equals_brute_force_over_all_four_actions():
    """Including generic and wrongly tailored messages (and so disengagement) does not beat the oracle."""
    dyn = DynamicsConfig()
    seqs = _all_sequences(4, 8)  # 65536
    returns = _simulate_patterns(dyn, seqs)
    assert optimal_return(dyn, 8) == pytest.approx(returns.max(), rel=1e-12)


def test_optimum_with_generic_better_and_other_rates():
    dyn = DynamicsConfig(generic_reward=120.0, tailored_reward=80.0, habituation_decay=0.3,
                         habituation_increment=0.2)
    seqs = _all_sequences(3, 9)  # none, generic, correct tailored
    returns = _simulate_patterns(dyn, seqs)
    assert optimal_return(dyn, 9) == pytest.approx(returns.max(), rel=1e-12)


def test_optimum_with_asymmetric_baselines_adds_expected_baseline():
    dyn = DynamicsConfig(baseline_steps=(1.0, 3.0))
    L = 10
    best = -np.inf
    for row in itertools.product((0, 1), repeat=L):
        h, r = 0.1, 0.0
        for m in row:
            h = min(1.0, h + 0.05) if m else 0.9 * h
            r += m * (1 - h) * 200.0
        best = max(best, r)
    expected_baseline = 1.0 + (L - 1) * 2.0  # c_0 = 0, then Bernoulli(0.5)
    assert optimal_return(dyn, L) == pytest.approx(best + expected_baseline, rel=1e-12)


def test_default_50_day_optimum_beats_always_message_and_threshold_policy():
    dyn = DynamicsConfig()
    always = _simulate_patterns(dyn, np.full((1, 50), 2))[0]
    assert always == pytest.approx(1535.0, abs=5.0)  # the paper: about 1535
    res = oracle(dyn, 50)
    assert res.optimal_return is not None
    assert res.optimal_return > always + 1000  # the ceiling is far above the myopic policy
    assert res.optimal_return >= res.threshold_policy_return
    assert res.threshold_policy_return > always
    assert 0.0 <= res.best_threshold <= 1.0
    assert "exact DP" in res.reason


def test_threshold_policy_value_matches_simulation():
    dyn = DynamicsConfig()
    value, tau = best_threshold_policy(dyn, 50)
    env = JitaiCohort(dyn, 1, 50, np.random.default_rng(0))
    total = 0.0
    for _ in range(50):
        a = env.context + 2 if env.habituation[0] < tau else np.zeros(1, dtype=np.int64)
        total += env.step(np.asarray(a)).reward[0]
    assert value == pytest.approx(total, rel=1e-12)
    # a single fixed threshold reproduces the same value
    v1, t1 = best_threshold_policy(dyn, 50, thresholds=np.array([tau]))
    assert v1 == pytest.approx(value) and t1 == tau


def test_optimum_is_none_where_not_defined():
    assert optimal_return(DynamicsConfig(variant="stochastic"), 12) is None
    assert optimal_return(DynamicsConfig(observed_features=("H", "D")), 12) is None
    assert optimal_return(DynamicsConfig(observed_features=("L", "H", "D")), 12) is None
    assert optimal_return(DynamicsConfig(wrong_tailored_reward=500.0), 12) is None
    res = oracle(DynamicsConfig(variant="stochastic"), 12)
    assert res.optimal_return is None and "deterministic" in res.reason
    res = oracle(DynamicsConfig(observed_features=("H", "D")), 12)
    assert res.threshold_policy_return is None and "context C observed" in res.reason


@pytest.mark.parametrize("dyn", [
    DynamicsConfig(),
    DynamicsConfig(generic_reward=120.0, tailored_reward=80.0, habituation_decay=0.3, habituation_increment=0.2),
    DynamicsConfig(habituation_decay=0.02, habituation_increment=0.15, tailored_reward=90.0, baseline_steps=(2.0, 2.0)),
], ids=["default", "generic-better", "slow-recovery"])
def test_simulator_and_oracle_agree_day_by_day(dyn):
    """The DP's optimal message sequence, run in the simulator, gives the DP's habituation every day and its optimum."""
    L = 50
    res = oracle(dyn, L)
    assert len(res.optimal_messages) == len(res.optimal_habituation) == L
    assert 0 < sum(res.optimal_messages) < L  # neither "always" nor "never" is optimal for these dynamics
    env = JitaiCohort(dyn, 3, L, np.random.default_rng(7))
    best_message = 1 if dyn.generic_reward >= dyn.tailored_reward else None
    total = np.zeros(3)
    for send, h_after in zip(res.optimal_messages, res.optimal_habituation):
        c = env.context.copy()
        if send:
            actions = np.full(3, best_message) if best_message is not None else c + 2
        else:
            actions = np.zeros(3, dtype=np.int64)
        step = env.step(actions)
        np.testing.assert_array_equal(step.habituation, h_after)  # bit for bit: one transition rule
        gain = (1.0 - h_after) * max(dyn.generic_reward, dyn.tailored_reward) if send else 0.0
        np.testing.assert_allclose(step.reward, np.asarray(dyn.baseline_steps)[c] + gain, rtol=1e-15)
        assert not step.disengaged.any() and env.active.all()
        total += step.reward
    # equal baselines make the context's contribution exact, so every simulated participant earns the optimum
    np.testing.assert_allclose(total, res.optimal_return, rtol=1e-12)
