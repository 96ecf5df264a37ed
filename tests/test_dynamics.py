"""The JITAI dynamics as pure functions (``environment/dynamics.py``): hand-computed days, and invariants under Hypothesis.

Default dynamics: dh = 0.1, eh = 0.05, dd = 0.1, ed = 0.4, mu_s = (0.1, 0.1), rho1 = 50, rho2 = 200,
rho3 = 0, threshold 0.99. Every expected number below is worked out by hand from docs/method.md §1.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bots_engine.config import DynamicsConfig
from bots_engine.environment import dynamics as dyn
from bots_engine.features import FEATURE_NAMES, FEATURES, get_feature

DEFAULT = DynamicsConfig()
unit = st.floats(0.0, 1.0, allow_nan=False)


def _state(**arrays) -> dyn.JitaiState:
    """The initial state of ``len(next(iter(arrays)))`` participants with some fields replaced."""
    n = len(next(iter(arrays.values())))
    return replace(dyn.initial_state(n), **{k: np.asarray(v) for k, v in arrays.items()})


# ----------------------------------------------------------------------------- the pieces, by hand
def test_initial_state():
    s = dyn.initial_state(3)
    assert s.n == 3 and s.day == 0
    np.testing.assert_array_equal(s.context, [0, 0, 0])
    np.testing.assert_array_equal(s.prob1, [0.5] * 3)
    np.testing.assert_array_equal(s.inferred, [0, 0, 0])
    np.testing.assert_array_equal(s.habituation, [0.1] * 3)
    np.testing.assert_array_equal(s.disengagement, [0.1] * 3)
    np.testing.assert_array_equal(s.steps, [0.1] * 3)
    assert s.active.all() and s.active.dtype == bool


def test_a_message_is_correct_when_generic_or_tailored_to_the_true_context():
    actions = np.array([0, 1, 2, 3, 0, 1, 2, 3])
    context = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    np.testing.assert_array_equal(dyn.is_correct(actions, context), [False, True, True, False,
                                                                     False, True, False, True])


def test_next_habituation():
    h = np.array([0.5, 0.5, 0.98, 0.0])
    message = np.array([True, False, True, False])
    np.testing.assert_allclose(dyn.next_habituation(h, message, DEFAULT), [0.55, 0.45, 1.0, 0.0])


def test_next_disengagement():
    d = np.array([0.5, 0.5, 0.5, 0.7])
    message = np.array([False, True, True, True])
    correct = np.array([True, True, False, False])  # "correct" without a message changes nothing
    np.testing.assert_allclose(dyn.next_disengagement(d, message, correct, DEFAULT), [0.5, 0.45, 0.9, 1.0])


def test_message_gain():
    params = DEFAULT.model_copy(update={"wrong_tailored_reward": 7.0})
    actions = np.array([0, 1, 2, 3, 2, 3])
    context = np.array([0, 0, 0, 0, 1, 1])
    gain = dyn.message_gain(actions, dyn.is_correct(actions, context), params)
    np.testing.assert_array_equal(gain, [0.0, 50.0, 200.0, 7.0, 7.0, 200.0])
    assert dyn.best_correct_gain(DEFAULT) == 200.0
    assert dyn.best_correct_gain(DEFAULT.model_copy(update={"generic_reward": 300.0})) == 300.0


def test_step_count_and_its_parts():
    params = DEFAULT.model_copy(update={"baseline_steps": (0.1, 0.3)})
    h_new = np.array([0.15, 0.15, 1.0])
    gain = np.array([200.0, 50.0, 200.0])
    np.testing.assert_allclose(dyn.message_value(h_new, gain), [170.0, 42.5, 0.0])
    np.testing.assert_allclose(dyn.step_count(h_new, gain, np.array([0, 1, 1]), params), [170.1, 42.8, 0.3])


def test_expected_baseline_total():
    params = DEFAULT.model_copy(update={"baseline_steps": (0.1, 0.3)})
    assert dyn.expected_baseline_total(params, 5) == pytest.approx(0.1 + 4 * 0.5 * 0.4)
    assert dyn.expected_baseline_total(params, 1) == pytest.approx(0.1)  # day 0 is always context 0


def test_observation_size():
    assert dyn.observation_size(DEFAULT, 50) == 3
    assert dyn.observation_size(DEFAULT.model_copy(update={"day_one_hot": True}), 7) == 10


# ----------------------------------------------------------------------------- one whole day, by hand
def test_one_deterministic_day_of_each_action():
    """From the initial state (c = 0, h = d = s = 0.1), one day of actions 0, 1, 2, 3."""
    rng = np.random.default_rng(0)
    state = dyn.initial_state(4)
    after, res = dyn.transition(state, np.array([0, 1, 2, 3]), DEFAULT, rng)
    # h': no message 0.9 * 0.1; a message 0.1 + 0.05
    np.testing.assert_allclose(res.habituation, [0.09, 0.15, 0.15, 0.15])
    # d': no message unchanged; correct (1, and 2 in context 0) 0.9 * 0.1; wrong (3) 0.1 + 0.4
    np.testing.assert_allclose(res.disengagement, [0.1, 0.09, 0.09, 0.5])
    # s' = 0.1 + (1 - h') rho: none, generic 50, correctly tailored 200, wrongly tailored 0
    np.testing.assert_allclose(res.reward, [0.1, 0.1 + 0.85 * 50, 0.1 + 0.85 * 200, 0.1])
    np.testing.assert_allclose(after.steps, res.reward)
    assert after.day == 1 and after.active.all() and not res.disengaged.any() and res.acted.all()
    np.testing.assert_array_equal(res.context, [0, 0, 0, 0])
    # the next context was drawn (sigma 0.1: perfect inference)
    np.testing.assert_array_equal(after.prob1, after.context.astype(float))
    np.testing.assert_array_equal(after.inferred, after.context)


def test_a_participant_who_reaches_the_threshold_leaves_with_reward_zero_and_stays_out():
    rng = np.random.default_rng(1)
    state = _state(disengagement=[0.7, 0.7], habituation=[0.2, 0.2])
    after, res = dyn.transition(state, np.array([3, 1]), DEFAULT, rng)  # wrong (c = 0) vs. generic
    np.testing.assert_allclose(res.disengagement, [1.0, 0.63])
    np.testing.assert_array_equal(res.disengaged, [True, False])
    assert res.reward[0] == 0.0 and res.reward[1] == pytest.approx(0.1 + 0.75 * 50)
    np.testing.assert_array_equal(after.active, [False, True])
    kept = (after.context[0], after.prob1[0], after.inferred[0], after.habituation[0], after.disengagement[0])
    later, res2 = dyn.transition(after, np.array([1, 0]), DEFAULT, rng)
    assert not later.active[0] and res2.reward[0] == 0.0 and not res2.acted[0] and not res2.disengaged[0]
    assert (later.context[0], later.prob1[0], later.inferred[0], later.habituation[0],
            later.disengagement[0]) == kept  # who left keeps their state, context included


def test_the_threshold_is_reached_at_equality():
    params = DEFAULT.model_copy(update={"disengagement_threshold": 0.5})
    _, res = dyn.transition(_state(disengagement=[0.1]), np.array([3]), params, np.random.default_rng(0))
    assert res.disengagement[0] == pytest.approx(0.5) and res.disengaged[0] and res.reward[0] == 0.0


def test_transition_checks_the_actions_and_changes_nothing_in_place():
    state = dyn.initial_state(3)
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        dyn.transition(state, np.array([0, 1]), DEFAULT, np.random.default_rng(0))
    with pytest.raises(ValueError, match="0..3"):
        dyn.transition(state, np.array([0, 4, 1]), DEFAULT, np.random.default_rng(0))
    before = {k: getattr(state, k).copy() for k in ("context", "prob1", "inferred", "habituation", "disengagement",
                                                     "steps", "active")}
    dyn.transition(state, np.array([1, 2, 3]), DEFAULT, np.random.default_rng(0))
    for k, v in before.items():
        np.testing.assert_array_equal(getattr(state, k), v)
    assert state.day == 0


def test_draw_context_with_noise_is_the_posterior_of_context_1():
    """sigma > 0.1: p1 = 1 / (1 + exp(-(x - 1/2) / sigma^2)) with x ~ N(c', sigma^2), and l = [p1 > 1/2]."""
    params = DEFAULT.model_copy(update={"context_noise": 0.5})
    state = dyn.initial_state(2000)
    rng = np.random.default_rng(3)
    drawn = dyn.draw_context(state, params, rng)
    rng = np.random.default_rng(3)  # the same draws, by hand
    c = (rng.random(2000) < 0.5).astype(np.int64)
    x = c + 0.5 * rng.standard_normal(2000)
    np.testing.assert_array_equal(drawn.context, c)
    np.testing.assert_allclose(drawn.prob1, 1.0 / (1.0 + np.exp(-(x - 0.5) / 0.25)))
    np.testing.assert_array_equal(drawn.inferred, (drawn.prob1 > 0.5).astype(np.int64))
    assert 0.45 < drawn.context.mean() < 0.55  # Bernoulli(0.5)
    assert 0.6 < (drawn.inferred == drawn.context).mean() < 0.95  # noisy inference: right most of the time


def test_gamma_around_has_the_mean_and_sd_asked_for():
    rng = np.random.default_rng(5)
    draws = dyn.gamma_around(np.full(200_000, 40.0), 5.0, rng)
    assert draws.min() > 0 and draws.mean() == pytest.approx(40.0, rel=0.01) and draws.std() == pytest.approx(5.0, rel=0.02)
    np.testing.assert_array_equal(dyn.gamma_around(np.zeros(3), 5.0, rng), [0.0, 0.0, 0.0])


@pytest.mark.parametrize("kind", ["uniform", "beta"])
def test_perturb_unit_stays_in_the_unit_interval_around_its_value(kind):
    params = DEFAULT.model_copy(update={"variant": "stochastic", "stochastic_kind": kind, "stochastic_width": 0.2,
                                        "stochastic_concentration": 50.0})
    v = np.full(100_000, 0.3)
    out = dyn.perturb_unit(v, params, np.random.default_rng(2))
    assert out.min() >= 0.0 and out.max() <= 1.0 and out.mean() == pytest.approx(0.3, abs=0.005)
    if kind == "uniform":
        assert out.min() >= 0.3 * 0.8 - 1e-12 and out.max() <= 0.3 * 1.2 + 1e-12
    else:  # Beta(k v, k (1 - v)): variance v (1 - v) / (k + 1)
        assert out.var() == pytest.approx(0.3 * 0.7 / 51, rel=0.05)


# ----------------------------------------------------------------------------- the observation and the feature table
def test_observe_reads_each_feature_from_its_row_in_the_configured_order():
    state = _state(context=[1, 0], prob1=[0.8, 0.3], inferred=[1, 0], habituation=[0.2, 0.4],
                   disengagement=[0.3, 0.6], steps=[12.0, 0.5])
    state = replace(state, day=3)
    params = DEFAULT.model_copy(update={"observed_features": ("T", "S", "D", "H", "L", "P", "C")})
    np.testing.assert_array_equal(dyn.observe(state, params, 10), [[1, 12.0, 0.3, 0.2, 1, 0.8, 1],
                                                                    [1, 0.5, 0.6, 0.4, 0, 0.3, 0]])
    for f in FEATURES:
        one = DEFAULT.model_copy(update={"observed_features": (f.letter,)})
        np.testing.assert_array_equal(dyn.observe(state, one, 10)[:, 0], f.value(state))
    assert FEATURE_NAMES == ("C", "P", "L", "H", "D", "S", "T") and get_feature("S").high == math.inf
    with pytest.raises(ValueError, match="allowed: C, P, L, H, D, S, T"):
        get_feature("X")


def test_the_day_vector_is_one_hot_and_empty_after_the_last_day():
    params = DEFAULT.model_copy(update={"observed_features": ("H",), "day_one_hot": True})
    obs = dyn.observe(replace(dyn.initial_state(2), day=2), params, 4)
    np.testing.assert_array_equal(obs, [[0.1, 0, 0, 1, 0], [0.1, 0, 0, 1, 0]])
    np.testing.assert_array_equal(dyn.observe(replace(dyn.initial_state(1), day=4), params, 4), [[0.1, 0, 0, 0, 0]])


# ----------------------------------------------------------------------------- invariants (Hypothesis)
params_st = st.builds(
    lambda dh, eh, dd, ed, thr, stochastic, kind, w: DynamicsConfig(
        habituation_decay=dh, habituation_increment=eh, disengagement_decay=dd, disengagement_increment=ed,
        disengagement_threshold=thr, variant="stochastic" if stochastic else "deterministic", stochastic_kind=kind,
        stochastic_width=w, observed_features=FEATURE_NAMES, context_noise=0.5),
    unit, unit, unit, unit, st.floats(0.01, 1.0), st.booleans(), st.sampled_from(["uniform", "beta"]), unit)


@settings(max_examples=60, deadline=None)
@given(params=params_st, h=st.lists(unit, min_size=1, max_size=8), d=st.lists(unit, min_size=1, max_size=8),
       actions=st.lists(st.integers(0, 3), min_size=1, max_size=8), seed=st.integers(0, 2**32 - 1))
def test_a_day_keeps_every_invariant(params, h, d, actions, seed):
    n = min(len(h), len(d), len(actions))
    a = np.array(actions[:n])
    state = _state(habituation=h[:n], disengagement=d[:n])
    after, res = dyn.transition(state, a, params, np.random.default_rng(seed))
    # h and d stay in [0, 1]; the reward is a step count (>= 0), or 0 for who leaves
    assert ((0 <= after.habituation) & (after.habituation <= 1)).all()
    assert ((0 <= after.disengagement) & (after.disengagement <= 1)).all()
    assert (res.reward >= 0).all() and (res.reward[res.disengaged] == 0).all()
    # who left reached the threshold; who stays is below it
    np.testing.assert_array_equal(res.disengaged, res.disengagement >= params.disengagement_threshold)
    np.testing.assert_array_equal(after.active, ~res.disengaged)
    assert after.day == 1 and (after.inferred == (after.prob1 > 0.5)).all()
    if params.variant == "deterministic":
        message = a != 0
        correct = dyn.is_correct(a, state.context)
        # a message never lowers h and its absence never raises it; d moves only after a message, down if correct
        assert (res.habituation[message] >= state.habituation[message]).all()
        assert (res.habituation[~message] <= state.habituation[~message]).all()
        np.testing.assert_array_equal(res.disengagement[~message], state.disengagement[~message])
        assert (res.disengagement[message & correct] <= state.disengagement[message & correct]).all()
        assert (res.disengagement[message & ~correct] >= state.disengagement[message & ~correct]).all()
        stay = ~res.disengaged
        np.testing.assert_allclose(res.reward[stay], 0.1 + (1 - res.habituation[stay]) *
                                   dyn.message_gain(a, correct, params)[stay])
    # the same generator state gives the same day: the function is pure
    again, res2 = dyn.transition(state, a, params, np.random.default_rng(seed))
    np.testing.assert_array_equal(res.reward, res2.reward)
    np.testing.assert_array_equal(after.context, again.context)


@settings(max_examples=25, deadline=None)
@given(params=params_st, seed=st.integers(0, 2**32 - 1), days=st.integers(1, 12))
def test_observed_features_stay_within_the_table_bounds_over_an_episode(params, seed, days):
    rng = np.random.default_rng(seed)
    state = dyn.initial_state(16)
    for _ in range(days):
        obs = dyn.observe(state, params, days)
        for j, f in enumerate(FEATURES):
            assert ((f.low <= obs[:, j]) & (obs[:, j] <= f.high)).all(), f.letter
        state, _ = dyn.transition(state, rng.integers(0, 4, size=16), params, rng)
        assert not (state.active & (state.disengagement >= params.disengagement_threshold)).any()
