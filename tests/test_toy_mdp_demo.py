"""The toy-MDP demonstration (docs/method.md §7): TS, BOTS and Q-learning against the optimal return."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bots_engine.baselines.q_learning import QLearner, QLearningConfig
from bots_engine.cli import main
from bots_engine.config import ConfigError
from bots_engine.environment.toy_mdps import toy_mdp
from bots_engine.simulation.toy_mdp_demo import ToyDemoSettings, toy_mdp_demo

EPISODES = 50  # the last 20% (10 episodes) are scored


@pytest.fixture(scope="module")
def demo():
    settings = ToyDemoSettings(episodes=EPISODES, repetitions=2, seed=0)
    return {n: toy_mdp_demo(n, settings).summary() for n in (1, 2, 3)}


def frac(summary, method):
    return summary["methods"][method]["mean"] / summary["optimal"]


def test_optimal_returns(demo):
    assert [demo[n]["optimal"] for n in (1, 2, 3)] == [1000.0, 109.0, 109.0]


def test_ts_reaches_the_optimum_on_mdp1_only(demo):
    assert frac(demo[1], "ts") >= 0.99
    # myopic: takes the 10 and is stuck in an absorbing state with nothing
    assert frac(demo[2], "ts") < 0.2
    assert frac(demo[3], "ts") < 0.2


def test_bots_reaches_90_percent_on_mdp1_and_mdp2_but_not_mdp3(demo):
    assert frac(demo[1], "bots") >= 0.9
    assert frac(demo[2], "bots") >= 0.9
    # one state-independent bias cannot serve states 1 and 2, which need opposite actions
    assert frac(demo[3], "bots") < 0.7
    assert demo[3]["methods"]["bots"]["mean"] < demo[3]["methods"]["q_learning"]["mean"] - 25


def test_q_learning_reaches_90_percent_everywhere(demo):
    for n in (1, 2, 3):
        assert frac(demo[n], "q_learning") >= 0.9


def test_summary_shape_and_as_run_returns(demo):
    s = demo[2]
    assert set(s["methods"]) == {"ts", "bots", "q_learning"}
    for m in s["methods"].values():
        assert {"mean", "se", "as_run_mean", "as_run_se"} <= m.keys()
    # Q-learning's episodes still explore (epsilon > 0), so they return less than its greedy policy
    assert s["methods"]["q_learning"]["as_run_mean"] < s["methods"]["q_learning"]["mean"]


def test_demo_is_deterministic():
    settings = ToyDemoSettings(episodes=8, repetitions=2, seed=5)
    a, b = toy_mdp_demo(1, settings, workers=1), toy_mdp_demo(1, settings, workers=2)
    for name in a.curves:
        assert np.array_equal(a.curves[name], b.curves[name])
    assert a.curves["bots"].shape == (2, 8)


def test_q_learning_update_by_hand():
    mdp = toy_mdp(2)
    agent = QLearner(mdp, QLearningConfig(epsilon_start=0.0, epsilon_end=0.0), episode_length=1)
    agent.run_episode(np.random.default_rng(0))
    # greedy with ties broken at random from state 0: one of the two actions was updated once
    q = agent.q[0]
    assert sorted(np.round(q, 6).tolist()) in ([0.0, 0.8], [0.0, 8.0])
    cfg = QLearningConfig()
    assert cfg.epsilon(0) == 1.0 and abs(cfg.epsilon(10_000) - 0.01) < 1e-12


def test_paper_decay_rate_is_available():
    cfg = QLearningConfig(epsilon_decay_rate=0.1)
    assert abs(cfg.epsilon(10) - (0.01 + 0.99 * np.exp(-1.0))) < 1e-12


def test_cli_mdp_writes_json(tmp_path, capsys):
    out = tmp_path / "mdp1.json"
    assert main(["mdp", "1", "--episodes", "10", "--reps", "1", "--workers", "1", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["mdp"] == 1 and data["optimal"] == 1000.0
    assert set(data["methods"]) == {"ts", "bots", "q_learning"}
    assert {"mean", "se"} <= data["methods"]["ts"].keys()
    text = capsys.readouterr().out
    assert "optimal return" in text and "Q-learning" in text


@pytest.mark.parametrize("argv, message", [
    (["--episodes", "2"], "episodes: must be in 5..100000"),
    (["--reps", "0"], "reps: must be in 1..1000"),
    (["--q-epsilon-decay", "-1"], "q_epsilon_decay: must be in (0, 10]"),
])
def test_cli_mdp_rejects_bad_arguments(argv, message, capsys):
    assert main(["mdp", "1", *argv]) == 2
    assert message in capsys.readouterr().err


def test_mdp_number_is_checked():
    with pytest.raises(SystemExit):
        main(["mdp", "4"])
    with pytest.raises(ValueError, match="toy MDP must be 1, 2 or 3"):
        toy_mdp(4)
    with pytest.raises(ConfigError):
        ToyDemoSettings(episodes=1)
