"""Deep-RL baselines (REINFORCE, PPO, DQN) in batch form, and the unlimited-episode mode."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from bots_engine.baselines.dqn import DQNAgent, ReplayBuffer
from bots_engine.baselines.ppo import generalised_advantages
from bots_engine.baselines.reinforce import discounted_returns_to_go
from bots_engine.baselines.rl_study import make_agent, rl_rounds
from bots_engine.cli import main
from bots_engine.config import ConfigError, DQNConfig, StudyConfig, episodes_schedule
from bots_engine.methods import method_names
from bots_engine.simulation import run_repetitions, run_study
from bots_engine.study.core import PHASE_RL, Study
from bots_engine.study.episode import DayOutcome, run_cohort
from bots_engine.study.summary import summarise


def _cfg(method: str, episodes: int, batch: int, length: int = 20, **baselines) -> StudyConfig:
    return StudyConfig().with_overrides(
        optimiser={"method": method, "recommendation_participants": 200},
        schedule={**episodes_schedule(episodes, batch, mrt_size=batch), "episode_length": length},
        baselines=baselines,
    )


def _random_policy_return(cfg: StudyConfig) -> float:
    traj = run_cohort(cfg.dynamics, cfg.schedule.episode_length, np.random.default_rng(99),
                      action_probabilities=np.full(4, 0.25), num_participants=400)
    return float(traj.returns.mean())


# ----------------------------------------------------------------------------- learning on a tiny budget
# The default JITAI dynamics with 20-day episodes: uniformly random actions return about 500
# (every wrong tailored message adds 0.4 to the disengagement risk). Measured with these seeds:
# REINFORCE 969, PPO 1067, DQN 1532 for the final policy on 200 fresh participants.
@pytest.mark.parametrize("method, episodes, batch, baselines, floor", [
    # one update per round at the paper's lr 6e-4 barely moves in 30 rounds; lr 0.01 shows the gradient is right
    ("reinforce", 120, 4, {"reinforce": {"learning_rate": 0.01}}, 800.0),
    ("ppo", 40, 5, {}, 850.0),
    ("dqn", 40, 1, {}, 1200.0),
])
def test_baseline_learns_beyond_random_policy(method, episodes, batch, baselines, floor):
    cfg = _cfg(method, episodes, batch, **baselines)
    random_return = _random_policy_return(cfg)
    assert 450 < random_return < 560
    res = run_study(cfg)
    assert res.recommended_return > floor > random_return + 250
    assert res.metrics["participants"] == episodes
    first = np.mean(res.metrics["per_round_mean_return"][:2])
    assert res.metrics["late_average_return"] > first  # the later cohorts do better than the first ones


@pytest.mark.parametrize("method", method_names("rl"))
def test_baseline_spends_exactly_the_schedule(method, tiny_config):
    cfg = tiny_config.with_overrides(optimiser={"method": method})
    rounds = list(rl_rounds(cfg))
    assert [r.proposal.size for r in rounds] == list(cfg.schedule.round_sizes)
    assert all(r.phase == PHASE_RL for r in rounds)
    slots = np.concatenate([r.proposal.slots for r in rounds])
    assert np.array_equal(slots, np.arange(cfg.schedule.total_participants))
    best = [r.best_value for r in rounds]
    assert best == sorted(best)  # a running maximum
    for r in rounds:
        t = r.trajectory
        assert np.all((t.probabilities[t.present] > 0) & (t.probabilities[t.present] <= 1))
        assert np.all(t.actions[~t.present] == -1)


@pytest.mark.parametrize("method", method_names("rl"))
def test_baseline_is_deterministic_and_independent_of_workers(method, tiny_config):
    cfg = tiny_config.with_overrides(optimiser={"method": method}, repetitions=2)
    a = run_repetitions(cfg, workers=1)
    b = run_repetitions(cfg, workers=2)
    for x, y in zip(a, b):
        assert np.array_equal(x.returns, y.returns)
        assert x.recommended_return == y.recommended_return
    assert not np.array_equal(a[0].returns, a[1].returns)  # repetitions differ


def test_rl_method_has_no_ask_tell_study(tiny_config):
    study = Study(tiny_config.with_overrides(optimiser={"method": "dqn"}))
    with pytest.raises(ValueError, match="simulated deep-RL baseline"):
        study.ask()


# ----------------------------------------------------------------------------- algorithm pieces
def test_discounted_returns_to_go_by_hand():
    r = np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 10.0]])
    g = discounted_returns_to_go(r, 0.5)
    assert np.allclose(g, [[1 + 0.5 * 2 + 0.25 * 3, 2 + 0.5 * 3, 3], [2.5, 5.0, 10.0]])


def test_generalised_advantages_by_hand():
    # one participant, three days, the second day terminal
    rewards = np.array([[1.0], [2.0], [3.0]])
    values = np.array([[0.5], [1.0], [2.0]])
    dones = np.array([[0.0], [1.0], [0.0]])
    last = np.array([4.0])
    g, lam = 0.9, 0.8
    adv = generalised_advantages(rewards, values, dones, last, g, lam)
    d2 = 3.0 + g * 4.0 - 2.0
    d1 = 2.0 - 1.0  # terminal: no bootstrap
    d0 = 1.0 + g * 1.0 - 0.5
    assert np.allclose(adv[:, 0], [d0 + g * lam * d1, d1, d2])


def test_replay_buffer_wraps_around():
    buf = ReplayBuffer(capacity=5, observation_size=1)
    for k in range(3):
        obs = np.full((3, 1), float(k))
        buf.add(obs, np.array([k] * 3), np.ones(3), obs, np.zeros(3))
    assert buf.size == 5
    assert sorted(buf.actions.tolist()) == [1, 1, 2, 2, 2]
    obs, actions, *_ = buf.sample(200, np.random.default_rng(0))
    assert set(actions.tolist()) == {1, 2}


def test_dqn_epsilon_schedule_target_sync_and_action_probabilities():
    cfg = DQNConfig(hidden_sizes=(8,), batch_size=4, epsilon_decrement=0.25, target_update_steps=3)
    agent = DQNAgent(observation_size=3, num_actions=4, cfg=cfg, seed=1)
    policy = agent.begin_round(2)
    rng = np.random.default_rng(0)
    x = np.array([[1.0, 0.0, 0.1, 0.1], [1.0, 1.0, 0.1, 0.1]])
    eps_seen = []
    for day in range(5):
        eps = agent.epsilon
        eps_seen.append(eps)
        actions, probs = policy.act(x, rng)
        with torch.no_grad():
            greedy = agent.q_net(torch.as_tensor(x[:, 1:], dtype=torch.float32)).argmax(1).numpy()
        assert np.allclose(probs, eps / 4 + (1 - eps) * (actions == greedy))
        out = DayOutcome(day=day, features=x, actions=actions, rewards=np.array([1.0, 2.0]), acted=np.ones(2, bool),
                         learn=np.ones(2, bool), terminated=np.zeros(2, bool), next_features=x, last_day=False)
        policy.observe(out)
        if agent.steps % 3 == 0:
            for p, q in zip(agent.q_net.parameters(), agent.target_net.parameters()):
                assert torch.equal(p, q)
    assert eps_seen == [1.0, 0.75, 0.5, 0.25, 0.01]
    assert agent.steps == 5 and agent.updates == 4  # no update before the buffer holds one minibatch (4)
    frozen = agent.evaluation_policy()
    _, p = frozen.act(x, rng)
    assert np.allclose(p, 1.0)  # evaluation is greedy


# ----------------------------------------------------------------------------- the unlimited-episode mode
def test_episodes_schedule():
    s = episodes_schedule(17, 1)  # the MRT keeps its 10 participants, then one episode per round
    assert (s["mrt_size"], s["sobol_size"], s["batch_sizes"]) == (10, 1, [1] * 6)
    s = episodes_schedule(23, 5, mrt_size=5)
    assert (s["mrt_size"], s["sobol_size"], s["batch_sizes"]) == (5, 5, [5, 5, 3])
    with pytest.raises(ConfigError, match="--episodes: must be at least MRT 10 \\+ 2 rounds of 1 = 12"):
        episodes_schedule(11, 1)
    with pytest.raises(ConfigError, match="--batch: must be >= 1"):
        episodes_schedule(10, 0)


def test_cli_unlimited_sequential_run(tmp_path, tiny_toml, capsys):
    out = tmp_path / "dqn"
    rc = main(["run", str(tiny_toml), "--method", "dqn", "--episodes", "14", "--sequential", "--out", str(out)])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())  # the tiny config's MRT has 4 participants
    assert summary["method"] == "dqn" and summary["participants"] == 14 and summary["schedule"] == "R11B1"
    assert len(summary["per_round_mean_return"]) == 11
    assert {"late_average_return", "recommended_return", "study_average_return"} <= summary.keys()
    for name in ("rounds.csv", "participants.csv", "decisions.csv", "config.toml"):
        assert (out / name).exists()
    assert "last 20% of participants" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["--episodes", "12", "--schedule", "R4B3"], "give one or the other"),
    (["--sequential"], "only with --episodes"),
    (["--episodes", "5", "--sequential"], "--episodes: must be at least MRT 4 + 2 rounds of 1 = 6"),
    (["--episodes", "10", "--batch", "0"], "--batch: must be >= 1"),
])
def test_cli_unlimited_mode_rejects_bad_arguments(argv, message, tiny_toml, capsys):
    assert main(["run", str(tiny_toml), "--method", "ppo", *argv]) == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("method", method_names("rl"))
def test_baseline_summary_matches_bots_summary_shape(method, tiny_config):
    bots = summarise(tiny_config, run_repetitions(tiny_config, 1, workers=1))
    cfg = tiny_config.with_overrides(optimiser={"method": method})
    rl = summarise(cfg, run_repetitions(cfg, 1, workers=1))
    assert rl.to_dict().keys() == bots.to_dict().keys()
    assert rl.method == method and rl.participants == bots.participants


def test_every_hyperparameter_lives_in_the_config():
    text = StudyConfig().to_toml()
    for section in ("[baselines.reinforce]", "[baselines.dqn]", "[baselines.ppo]"):
        assert section in text
    c = StudyConfig.from_dict({"baselines": {"ppo": {"horizon": 10, "clip": 0.2}}, "optimiser": {"method": "ppo"}})
    assert make_agent(c).cfg.horizon == 10 and make_agent(c).cfg.clip == 0.2
    with pytest.raises(ConfigError, match="baselines.dqn.learning_rate"):
        StudyConfig.from_dict({"baselines": {"dqn": {"learning_rate": -1}}})
