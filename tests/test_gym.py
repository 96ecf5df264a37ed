"""Gymnasium wrappers pass the env checker; toy MDP optima by independent backward induction."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from bots_engine.config import DynamicsConfig
from bots_engine.environment.gym_env import JitaiEnv, ToyMDPEnv
from bots_engine.environment.toy_mdps import EPISODE_LENGTH, ToyMDPCohort, toy_mdp

# docs/method.md §7, written out independently of the implementation: (state, action) -> (next, reward)
SPEC_MDPS = {
    1: ({(0, 0): (0, 0), (0, 1): (1, 10), (1, 0): (0, 10), (1, 1): (1, 0)}, [0]),
    2: ({(0, 0): (0, 1), (0, 1): (1, 10), (1, 0): (1, 0), (1, 1): (1, 0)}, [0]),
    3: ({(0, 0): (0, 0), (0, 1): (0, 0), (1, 0): (0, 10), (1, 1): (1, 1),
         (2, 0): (2, 1), (2, 1): (3, 10), (3, 0): (3, 0), (3, 1): (3, 0)}, [1, 2]),
}


def _backward_induction(table, starts, horizon):
    states = sorted({s for s, _ in table})
    v = {s: 0.0 for s in states}
    for _ in range(horizon):
        v = {s: max(r + v[s2] for (s1, a), (s2, r) in table.items() if s1 == s) for s in states}
    return sum(v[s] for s in starts) / len(starts)


def _check(env):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "no spec" render-mode notice
        check_env(env, skip_render_check=True)


def test_jitai_env_passes_checker():
    _check(JitaiEnv())
    _check(JitaiEnv(DynamicsConfig(observed_features=("P", "L", "S", "T"), context_noise=1.0, day_one_hot=True),
                    episode_length=7))


@pytest.mark.parametrize("number", [1, 2, 3])
def test_toy_env_passes_checker(number):
    _check(ToyMDPEnv(number))


def test_jitai_env_spaces_and_truncation():
    env = JitaiEnv(episode_length=5)
    assert env.action_space.n == 4
    assert env.observation_space.shape == (3,)
    obs, info = env.reset(seed=0)
    np.testing.assert_allclose(obs, [0.0, 0.1, 0.1], rtol=1e-6)
    assert obs.dtype == np.float32 and info == {}
    total = 0.0
    for t in range(5):
        obs, r, term, trunc, info = env.step(0)
        total += r
        assert not term and trunc == (t == 4)
        assert set(info) == {"context", "habituation", "disengagement"}
    assert total == pytest.approx(0.5)
    assert info["habituation"] == pytest.approx(0.1 * 0.9**5)


def test_jitai_env_terminates_on_disengagement():
    env = JitaiEnv()
    env.reset(seed=3)
    history = []
    for _ in range(3):
        c = int(env._cohort.context[0])
        obs, r, term, trunc, info = env.step(3 - c)  # wrongly tailored
        history.append((r, term, trunc, info["disengagement"]))
    assert [h[1] for h in history] == [False, False, True]
    assert not any(h[2] for h in history)
    np.testing.assert_allclose([h[0] for h in history], [0.1, 0.1, 0.0])
    np.testing.assert_allclose([h[3] for h in history], [0.5, 0.9, 1.0])


def test_gym_env_requires_reset():
    with pytest.raises(RuntimeError, match="reset"):
        JitaiEnv().step(0)
    with pytest.raises(RuntimeError, match="reset"):
        ToyMDPEnv(1).step(0)


@pytest.mark.parametrize("number", [1, 2, 3])
def test_toy_mdp_tables_match_spec(number):
    mdp = toy_mdp(number)
    table, starts = SPEC_MDPS[number]
    for (s, a), (s2, r) in table.items():
        assert mdp.transitions[s, a] == s2
        assert mdp.rewards[s, a] == r
    assert list(mdp.start_states) == starts
    assert mdp.num_actions == 2


@pytest.mark.parametrize("number,expected", [(1, 1000.0), (2, 109.0), (3, 109.0)])
def test_toy_mdp_optimal_returns(number, expected):
    table, starts = SPEC_MDPS[number]
    independent = _backward_induction(table, starts, EPISODE_LENGTH)
    assert independent == expected  # 1: alternate 0/1; 2 and 3: 99 small rewards then the 10
    assert toy_mdp(number).optimal_return() == expected
    assert toy_mdp(number).optimal_return(7) == _backward_induction(table, starts, 7)


def test_toy_env_episode_and_optimal_play():
    env = ToyMDPEnv(1)
    state, _ = env.reset(seed=0)
    assert state == 0
    total, trunc = 0.0, False
    for _ in range(EPISODE_LENGTH):
        state, r, term, trunc, _ = env.step(1 - state)  # alternate: always 10
        total += r
        assert not term
    assert trunc and total == 1000.0


def test_toy_cohort_vectorised_and_start_states():
    cohort = ToyMDPCohort(toy_mdp(3), 4000, np.random.default_rng(0))
    assert cohort.observe().shape == (4000, 3)
    assert set(np.unique(cohort.state)) == {1, 2}
    assert np.mean(cohort.state == 1) == pytest.approx(0.5, abs=0.03)
    r = cohort.step(np.zeros(4000, dtype=int))
    np.testing.assert_array_equal(r, np.where(cohort.state == 0, 10.0, 1.0))
    with pytest.raises(ValueError, match="0..1"):
        cohort.step(np.full(4000, 2))
    with pytest.raises(ValueError, match="1, 2 or 3"):
        toy_mdp(4)
