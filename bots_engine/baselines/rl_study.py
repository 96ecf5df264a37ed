"""Run a deep-RL baseline through a study's round schedule, with the same results as a BOTS study.

The baseline spends exactly the study's participants: every round of the schedule - the MRT and
Sobol rounds of a BOTS study included - is an ordinary round of the agent, whose participants run
in parallel as one vectorised cohort. The agent learns between rounds (REINFORCE), every
``horizon`` days (PPO) or every day (DQN), as its module says. Each round yields the same
:class:`~bots_engine.study.results.RoundResult` as a BOTS round, so the summary, CSV files, charts
and comparisons treat every method alike. The final agent is scored, frozen, on fresh simulated
participants (the "recommended" return): DQN acts greedily, the policy-gradient agents sample
from their policy.

Seeds: the environment and action draws of round ``i`` use ``round_seed(seed, rep, i, SIMULATION)`` like a
BOTS round; the network initialisation and minibatch sampling use stream ``AGENT`` of round 0
(:class:`bots_engine.common.SeedStream`).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import cast

import numpy as np

from ..common import SeedStream
from ..config import NUM_ACTIONS, StudyConfig
from ..methods import get_method, method_names
from ..study.core import PHASE_RL, RoundProposal, round_seed
from ..study.episode import run_policy
from ..study.results import RECOMMENDATION_ROUND, RoundResult
from .dqn import DQNAgent
from .ppo import PPOAgent
from .reinforce import ReinforceAgent

AGENT_SEED_STREAM = SeedStream.AGENT  # 2
AGENTS = {"reinforce": ReinforceAgent, "ppo": PPOAgent, "dqn": DQNAgent}
"""Agent classes by the key a method names (``bots_engine.methods.MethodSpec.agent``); each takes
``(obs_size, num_actions, its section of config.baselines, seed)``."""


def make_agent(config: StudyConfig, repetition: int = 0) -> ReinforceAgent | PPOAgent | DQNAgent:
    """A fresh agent for ``config.optimiser.method`` (a method of the ``rl`` family)."""
    spec = get_method(config.optimiser.method)
    if spec.family != "rl":
        raise ValueError(f"{spec.name!r} is not a deep-RL baseline (expected one of {', '.join(method_names('rl'))})")
    obs_size = config.num_features - 1
    seed = round_seed(config.seed, repetition, 0, AGENT_SEED_STREAM)
    agent = cast(str, spec.agent)  # every rl method names its agent
    return AGENTS[agent](obs_size, NUM_ACTIONS, getattr(config.baselines, agent), seed)


def _proposal(round_index: int, size: int, first_slot: int, seconds: float) -> RoundProposal:
    return RoundProposal(round_index=round_index, phase=PHASE_RL, size=size, first_slot=first_slot, prior=None,
                         beta=np.zeros((size, NUM_ACTIONS)), noise_sd=np.zeros((size, NUM_ACTIONS)), ask_seconds=seconds)


def rl_rounds(config: StudyConfig, repetition: int = 0, agent=None) -> Iterator[RoundResult]:
    """Run the baseline round by round, yielding each finished round."""
    agent = make_agent(config, repetition) if agent is None else agent
    total, count, slot, best = 0.0, 0, 0, -np.inf
    for i, size in enumerate(config.schedule.round_sizes):
        t0 = time.perf_counter()
        policy = agent.begin_round(size)
        rng = np.random.default_rng(round_seed(config.seed, repetition, i, SeedStream.SIMULATION))
        traj = run_policy(config.dynamics, config.schedule.episode_length, rng, policy, size)
        t1 = time.perf_counter()
        agent.end_round(traj)
        t2 = time.perf_counter()
        total += float(traj.returns.sum())
        count += size
        best = max(best, float(traj.returns.max()))  # best single participant so far
        yield RoundResult(repetition=repetition, proposal=_proposal(i, size, slot, 0.0), trajectory=traj,
                          best_value=best, best_values=None, cumulative_mean_return=total / count,
                          timings={"ask": 0.0, "simulate": t1 - t0, "tell": t2 - t1})
        slot += size


def score_agent(config: StudyConfig, agent, repetition: int) -> float:
    """Mean return of the frozen final agent on fresh simulated participants."""
    n = config.optimiser.recommendation_participants
    rng = np.random.default_rng(round_seed(config.seed, repetition, RECOMMENDATION_ROUND, SeedStream.SIMULATION))
    traj = run_policy(config.dynamics, config.schedule.episode_length, rng, agent.evaluation_policy(), n)
    return float(traj.returns.mean())
