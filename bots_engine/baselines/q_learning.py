"""Tabular Q-learning with an epsilon-greedy behaviour policy, for the toy MDPs (docs/method.md §5, §7).

Hyperparameters, all in :class:`QLearningConfig`: learning rate 0.8, discount 0.99 and epsilon
decaying from 1 to 0.01 per episode as ``eps_k = 0.01 + 0.99 exp(-rate k)`` - the paper's - with
**rate 0.02 instead of the paper's 0.1** (inside its search range 0.01-0.5). With 0.1, epsilon
reaches its floor within about 40 episodes, before the value of MDP3's self-loop (reward 1 a day,
forever) has propagated past the myopic action's 10 that leads to an absorbing state; the greedy
policy then locks in the myopic action in about half of the runs (measured over 40 seeds: 68% of
the optimal return after 100 episodes, 77% after 500; MDP2 misses in a few runs too). With 0.02
all 40 seeds reach the optimum of all three MDPs within 100 episodes. ``epsilon_decay_rate=0.1``
reproduces the paper's setting.

Update after every step: ``Q(s,a) <- Q(s,a) + lr (r + gamma max_a' Q(s',a') - Q(s,a))``. The end
of an episode is a time limit, not a terminal state - the state does not contain the time - so the
last step bootstraps like any other (treating it as terminal would, at learning rate 0.8, drag the
value of whatever pair came last down to its immediate reward every episode). Ties in ``argmax Q`` are broken at random
while exploring and towards the lowest action when the greedy policy is evaluated.

Two returns per episode: the *behaviour* return of the episode actually run (exploration
included) and the *greedy* return of the policy ``argmax_a Q(s, a)`` learned so far, evaluated
exactly on the deterministic MDP (averaged over its start states). Q-learning is off-policy: its
product is the greedy policy, so the toy-MDP demonstration reports the greedy return and shows
the behaviour return beside it (with epsilon's floor of 0.01 over 100 steps, a single exploratory
step into an absorbing state costs the behaviour return a large share).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..environment.toy_mdps import EPISODE_LENGTH, ToyMDP


@dataclass(frozen=True)
class QLearningConfig:
    learning_rate: float = 0.8
    gamma: float = 0.99
    epsilon_start: float = 1.0
    epsilon_end: float = 0.01
    epsilon_decay_rate: float = 0.02  # the paper's 0.1 locks MDP3 into the myopic policy in half the runs

    def epsilon(self, episode: int) -> float:
        return self.epsilon_end + (self.epsilon_start - self.epsilon_end) * math.exp(-self.epsilon_decay_rate * episode)


class QLearner:
    """A Q-table for one MDP, learning one episode at a time."""

    def __init__(self, mdp: ToyMDP, cfg: QLearningConfig = QLearningConfig(), episode_length: int = EPISODE_LENGTH):
        self.mdp = mdp
        self.cfg = cfg
        self.episode_length = episode_length
        self.q = np.zeros((mdp.num_states, mdp.num_actions))
        self.episodes = 0

    def run_episode(self, rng: np.random.Generator) -> float:
        """One learning episode; returns its (behaviour) return."""
        mdp, cfg, q = self.mdp, self.cfg, self.q
        eps = cfg.epsilon(self.episodes)
        s = int(rng.choice(mdp.start_states))
        total = 0.0
        for _ in range(self.episode_length):
            if rng.random() < eps:
                a = int(rng.integers(mdp.num_actions))
            else:
                best = np.flatnonzero(q[s] == q[s].max())
                a = int(rng.choice(best))
            r, s_next = float(mdp.rewards[s, a]), int(mdp.transitions[s, a])
            target = r + cfg.gamma * q[s_next].max()
            q[s, a] += cfg.learning_rate * (target - q[s, a])
            total += r
            s = s_next
        self.episodes += 1
        return total

    def greedy_return(self) -> float:
        """Return of ``argmax_a Q(s, a)``, averaged over the start states (the MDP is deterministic)."""
        totals = []
        for start in self.mdp.start_states:
            s, total = start, 0.0
            for _ in range(self.episode_length):
                a = int(np.argmax(self.q[s]))
                total += float(self.mdp.rewards[s, a])
                s = int(self.mdp.transitions[s, a])
            totals.append(total)
        return float(np.mean(totals))
