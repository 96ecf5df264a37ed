"""Run one round's cohort through whole episodes under a cohort policy.

All participants of the cohort advance together, one vectorised day at a time. A policy is
anything with ``act(features, rng) -> (actions, probabilities)`` and ``observe(DayOutcome)``:
xTS participants (:class:`ThompsonPolicy`), MRT participants (:class:`RandomisedPolicy`) and the
deep-RL baselines (``bots_engine.baselines``) all run through the same loop, :func:`run_policy`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, cast

import numpy as np

from ..config import NUM_ACTIONS, DynamicsConfig
from ..environment.jitai import JitaiCohort
from ..policy.thompson import GaussianPrior, ThompsonCohort


@dataclass
class CohortTrajectory:
    """Per participant-day records of one cohort, arrays of shape ``(N, L, ...)``.

    ``features`` is the xTS feature vector ``[1, obs]`` at decision time; ``habituation`` and
    ``disengagement`` are the values *after* that day's action. ``present`` marks the days a
    participant was still in the study (made a decision); ``learn`` the days whose reward was
    observed (present and did not disengage on that day - the leaving day's reward is 0 and is
    not used for learning). Actions on absent days are -1.
    """

    features: np.ndarray
    actions: np.ndarray
    probabilities: np.ndarray
    rewards: np.ndarray
    habituation: np.ndarray
    disengagement: np.ndarray
    context: np.ndarray
    present: np.ndarray
    learn: np.ndarray

    @property
    def returns(self) -> np.ndarray:
        return self.rewards.sum(axis=1)

    @property
    def disengaged(self) -> np.ndarray:
        return (self.present & ~self.learn).any(axis=1)

    @property
    def days_in_study(self) -> np.ndarray:
        return self.present.sum(axis=1)

    def learning_data(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(features (k, F), actions (k,), rewards (k,))`` of every observed participant-day."""
        m = self.learn
        return self.features[m], self.actions[m], self.rewards[m]

    def action_counts(self) -> np.ndarray:
        a = self.actions[self.present]
        return np.bincount(a, minlength=NUM_ACTIONS)


@dataclass
class DayOutcome:
    """What one study day did to a cohort, handed to :meth:`CohortPolicy.observe` (arrays ``(N, ...)``).

    ``features`` / ``next_features`` are ``[1, obs]`` before and after the day; ``acted`` marks who
    was still in the study, ``learn`` whose reward was observed, ``terminated`` who disengaged on
    this day (reward 0, no next state), ``last_day`` whether the episode ends after this day.
    """

    day: int
    features: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    acted: np.ndarray
    learn: np.ndarray
    terminated: np.ndarray
    next_features: np.ndarray
    last_day: bool


class CohortPolicy(Protocol):
    """Anything that picks one action per participant each day and may learn from the outcome."""

    def act(self, features: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Actions ``(N,)`` and the probability with which each was chosen."""

    def observe(self, outcome: DayOutcome) -> None:
        """Feedback after every day (learning within the episode, replay buffers, ...)."""


class ThompsonPolicy:
    """xTS participants: each learns from its own observed rewards within the episode."""

    def __init__(self, sampler: ThompsonCohort):
        self.sampler = sampler

    def act(self, features, rng):
        return self.sampler.act(features, rng)

    def observe(self, outcome: DayOutcome) -> None:
        self.sampler.update(outcome.features, outcome.actions, outcome.rewards, outcome.learn)


class RandomisedPolicy:
    """MRT participants: independent draws from a fixed action distribution every day."""

    def __init__(self, action_probabilities: np.ndarray):
        self.p = np.asarray(action_probabilities, dtype=float)
        self.cum = np.cumsum(self.p)

    def act(self, features, rng):
        n = features.shape[0]
        actions = np.minimum(np.searchsorted(self.cum, rng.random(n), side="right"), len(self.p) - 1)
        return actions, self.p[actions]

    def observe(self, outcome: DayOutcome) -> None:
        return None


def run_policy(dynamics: DynamicsConfig, episode_length: int, rng: np.random.Generator, policy: CohortPolicy,
               num_participants: int) -> CohortTrajectory:
    """Simulate whole episodes of ``num_participants`` JITAI participants under ``policy``."""
    n, L = int(num_participants), int(episode_length)
    env = JitaiCohort(dynamics, n, L, rng)
    F = 1 + env.observation_size
    out = CohortTrajectory(
        features=np.zeros((n, L, F)), actions=np.full((n, L), -1, dtype=np.int64), probabilities=np.zeros((n, L)),
        rewards=np.zeros((n, L)), habituation=np.zeros((n, L)), disengagement=np.zeros((n, L)),
        context=np.zeros((n, L), dtype=np.int64), present=np.zeros((n, L), dtype=bool), learn=np.zeros((n, L), dtype=bool),
    )
    x = np.empty((n, F))
    x[:, 0] = 1.0
    x[:, 1:] = env.observe()
    for t in range(L):
        actions, probs = policy.act(x, rng)
        res = env.step(actions)
        learn = res.acted & ~res.disengaged
        x_next = np.empty_like(x)
        x_next[:, 0] = 1.0
        x_next[:, 1:] = env.observe()
        policy.observe(DayOutcome(day=t, features=x, actions=actions, rewards=res.reward, acted=res.acted, learn=learn,
                                  terminated=res.disengaged, next_features=x_next, last_day=t == L - 1))
        out.features[:, t] = x
        out.actions[:, t] = np.where(res.acted, actions, -1)
        out.probabilities[:, t] = np.where(res.acted, probs, 0.0)
        out.rewards[:, t] = res.reward
        out.habituation[:, t] = res.habituation
        out.disengagement[:, t] = res.disengagement
        out.context[:, t] = res.context
        out.present[:, t] = res.acted
        out.learn[:, t] = learn
        x = x_next
        if not env.active.any():
            break
    return out


def run_cohort(dynamics: DynamicsConfig, episode_length: int, rng: np.random.Generator, *, prior: GaussianPrior | None = None,
               beta: np.ndarray | None = None, noise_sd: np.ndarray | None = None,
               action_probabilities: np.ndarray | None = None, num_participants: int | None = None,
               probability_nodes: int = 64) -> CohortTrajectory:
    """Simulate whole episodes of one BOTS / TS cohort.

    xTS cohort: give ``prior``, ``beta (N, A)`` and ``noise_sd (N, A)``; each participant starts from
    ``prior`` and learns within its episode. Random (MRT) cohort: give ``action_probabilities (A,)``
    and ``num_participants``.
    """
    if action_probabilities is not None:
        return run_policy(dynamics, episode_length, rng, RandomisedPolicy(action_probabilities),
                          cast(int, num_participants))  # a random cohort gives its size
    # an xTS cohort gives its prior, beta and noise_sd
    beta = cast(np.ndarray, beta)
    sampler = ThompsonCohort(cast(GaussianPrior, prior), beta, cast(np.ndarray, noise_sd), probability_nodes)
    return run_policy(dynamics, episode_length, rng, ThompsonPolicy(sampler), beta.shape[0])
