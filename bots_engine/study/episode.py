"""Run one round's cohort through whole episodes: xTS participants or MRT (random) participants.

All participants of the cohort advance together, one vectorised day at a time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import DynamicsConfig
from ..environment.jitai import NUM_ACTIONS, JitaiCohort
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


def run_cohort(dynamics: DynamicsConfig, episode_length: int, rng: np.random.Generator, *, prior: GaussianPrior | None = None,
               beta: np.ndarray | None = None, noise_sd: np.ndarray | None = None,
               action_probabilities: np.ndarray | None = None, num_participants: int | None = None,
               probability_nodes: int = 64) -> CohortTrajectory:
    """Simulate whole episodes of one cohort.

    xTS cohort: give ``prior``, ``beta (N, A)`` and ``noise_sd (N, A)``; each participant starts from
    ``prior`` and learns within its episode. Random (MRT) cohort: give ``action_probabilities (A,)``
    and ``num_participants``.
    """
    randomised = action_probabilities is not None
    n = int(num_participants) if randomised else beta.shape[0]
    env = JitaiCohort(dynamics, n, episode_length, rng)
    L = episode_length
    F = 1 + env.observation_size
    out = CohortTrajectory(
        features=np.zeros((n, L, F)), actions=np.full((n, L), -1, dtype=np.int64), probabilities=np.zeros((n, L)),
        rewards=np.zeros((n, L)), habituation=np.zeros((n, L)), disengagement=np.zeros((n, L)),
        context=np.zeros((n, L), dtype=np.int64), present=np.zeros((n, L), dtype=bool), learn=np.zeros((n, L), dtype=bool),
    )
    sampler = None if randomised else ThompsonCohort(prior, beta, noise_sd, probability_nodes)
    if randomised:
        p = np.asarray(action_probabilities, dtype=float)
        cum = np.cumsum(p)
    x = np.empty((n, F))
    x[:, 0] = 1.0
    for t in range(L):
        x[:, 1:] = env.observe()
        if randomised:
            actions = np.minimum(np.searchsorted(cum, rng.random(n), side="right"), NUM_ACTIONS - 1)
            probs = p[actions]
        else:
            actions, probs = sampler.act(x, rng)
        res = env.step(actions)
        learn = res.acted & ~res.disengaged
        if sampler is not None:
            sampler.update(x, actions, res.reward, learn)
        out.features[:, t] = x
        out.actions[:, t] = np.where(res.acted, actions, -1)
        out.probabilities[:, t] = np.where(res.acted, probs, 0.0)
        out.rewards[:, t] = res.reward
        out.habituation[:, t] = res.habituation
        out.disengagement[:, t] = res.disengagement
        out.context[:, t] = res.context
        out.present[:, t] = res.acted
        out.learn[:, t] = learn
        if not env.active.any():
            break
    return out
