"""The three deterministic toy MDPs of docs/method.md §7 (two actions, episodes of 100 steps).

| MDP | states, start        | transitions (s,a -> s')                           | rewards (s,a -> r)                          |
|-----|----------------------|---------------------------------------------------|---------------------------------------------|
| 1   | {0,1}, start 0       | 0,0->0; 0,1->1; 1,0->0; 1,1->1                    | 0,0:0; 0,1:10; 1,0:10; 1,1:0                |
| 2   | {0,1}, start 0       | 0,0->0; 0,1->1; 1,.->1                            | 0,0:1; 0,1:10; 1,.:0                        |
| 3   | {0,1,2,3}, start 1|2 | 0,.->0; 1,0->0; 1,1->1; 2,0->2; 2,1->3; 3,.->3    | 0,.:0; 1,0:10; 1,1:1; 2,0:1; 2,1:10; 3,.:0 |

:class:`ToyMDPCohort` runs ``N`` episodes as arrays with the same ``observe`` / ``step`` shape as
:class:`~bots_engine.environment.jitai.JitaiCohort`; the observation is the one-hot state without
its first entry (so ``[1, obs]`` is an identifiable linear feature vector for TS).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

EPISODE_LENGTH = 100


@dataclass(frozen=True)
class ToyMDP:
    number: int
    transitions: np.ndarray  # (S, A) next state
    rewards: np.ndarray  # (S, A)
    start_states: tuple[int, ...]

    @property
    def num_states(self) -> int:
        return self.transitions.shape[0]

    @property
    def num_actions(self) -> int:
        return self.transitions.shape[1]

    def optimal_return(self, episode_length: int = EPISODE_LENGTH) -> float:
        """Expected optimal return by backward induction (uniform over start states)."""
        v = np.zeros(self.num_states)
        for _ in range(episode_length):
            v = (self.rewards + v[self.transitions]).max(axis=1)
        return float(np.mean([v[s] for s in self.start_states]))


TOY_MDPS: dict[int, ToyMDP] = {
    1: ToyMDP(1, np.array([[0, 1], [0, 1]]), np.array([[0.0, 10.0], [10.0, 0.0]]), (0,)),
    2: ToyMDP(2, np.array([[0, 1], [1, 1]]), np.array([[1.0, 10.0], [0.0, 0.0]]), (0,)),
    3: ToyMDP(3, np.array([[0, 0], [0, 1], [2, 3], [3, 3]]),
              np.array([[0.0, 0.0], [10.0, 1.0], [1.0, 10.0], [0.0, 0.0]]), (1, 2)),
}


def toy_mdp(number: int) -> ToyMDP:
    if number not in TOY_MDPS:
        raise ValueError(f"toy MDP must be 1, 2 or 3, got {number!r}")
    return TOY_MDPS[number]


class ToyMDPCohort:
    """``N`` episodes of a toy MDP advanced together."""

    def __init__(self, mdp: ToyMDP, num_participants: int, rng: np.random.Generator, episode_length: int = EPISODE_LENGTH):
        self.mdp = mdp
        self.n = int(num_participants)
        self.rng = rng
        self.episode_length = episode_length
        self.reset()

    @property
    def observation_size(self) -> int:
        return self.mdp.num_states - 1

    def reset(self) -> np.ndarray:
        starts = np.asarray(self.mdp.start_states)
        self.state = starts[self.rng.integers(0, len(starts), size=self.n)]
        self.day = 0
        self.active = np.ones(self.n, dtype=bool)
        return self.observe()

    def observe(self) -> np.ndarray:
        return np.eye(self.mdp.num_states)[self.state][:, 1:]

    def step(self, actions: np.ndarray) -> np.ndarray:
        a = np.asarray(actions, dtype=np.int64)
        if ((a < 0) | (a >= self.mdp.num_actions)).any():
            raise ValueError(f"actions must be in 0..{self.mdp.num_actions - 1}")
        reward = self.mdp.rewards[self.state, a]
        self.state = self.mdp.transitions[self.state, a]
        self.day += 1
        if self.day >= self.episode_length:
            self.active[:] = False
        return reward
