"""Deep Q-network in batch form (Mnih et al. 2015; docs/method.md §5).

Hyperparameters: :class:`bots_engine.config.DQNConfig` (TOML ``[baselines.dqn]``) - two hidden
layers of 128, minibatch 64, Adam with learning rate 5e-4, discount 0.99, epsilon-greedy from 1 to
0.01 with a linear decrement of 0.001, target network replaced every 1000 steps, rewards scaled by
0.01, Huber loss, replay capacity 100,000 transitions.

Batch form: all participants of a round run in parallel. One *step* of the algorithm is one study
day of the round: every participant still in the study acts epsilon-greedily, the day's
transitions ``(s, a, r, s', done)`` enter the replay buffer, and the agent takes one gradient step
on the loss averaged over one minibatch of 64 per participant acting that day (the gradient
"averaged across the round's episodes"). Epsilon decreases and the target-network counter
advances once per step, so a schedule with many short rounds gives DQN many more steps than one
with a few large rounds. ``done`` is set on disengagement only: the end of the episode is a time
limit that the observation does not show, so the last day bootstraps from the state after it, as
in PPO (Pardo et al. 2018). The agent learns during rounds as well as across them; in a real study
that would need the phones to sync with a server daily, which is exactly what the paper's batch
DQN assumes.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from ..config import DQNConfig
from ..study.episode import CohortTrajectory, DayOutcome
from .networks import mlp, observations, seeded_init


class ReplayBuffer:
    """Ring buffer of transitions, sampled uniformly."""

    def __init__(self, capacity: int, observation_size: int):
        self.capacity = int(capacity)
        self.obs = np.zeros((capacity, observation_size), dtype=np.float32)
        self.next_obs = np.zeros((capacity, observation_size), dtype=np.float32)
        self.actions = np.zeros(capacity, dtype=np.int64)
        self.rewards = np.zeros(capacity, dtype=np.float32)
        self.dones = np.zeros(capacity, dtype=np.float32)
        self.size = 0
        self._next = 0

    def add(self, obs: np.ndarray, actions: np.ndarray, rewards: np.ndarray, next_obs: np.ndarray,
            dones: np.ndarray) -> None:
        for start in range(0, len(actions), self.capacity):
            chunk = slice(start, start + self.capacity)
            k = len(actions[chunk])
            idx = (self._next + np.arange(k)) % self.capacity
            self.obs[idx], self.actions[idx], self.rewards[idx] = obs[chunk], actions[chunk], rewards[chunk]
            self.next_obs[idx], self.dones[idx] = next_obs[chunk], dones[chunk]
            self._next = int((self._next + k) % self.capacity)
            self.size = min(self.capacity, self.size + k)

    def sample(self, n: int, rng: np.random.Generator) -> tuple[torch.Tensor, ...]:
        idx = rng.integers(0, self.size, size=n)
        return (torch.as_tensor(self.obs[idx]), torch.as_tensor(self.actions[idx]), torch.as_tensor(self.rewards[idx]),
                torch.as_tensor(self.next_obs[idx]), torch.as_tensor(self.dones[idx]))


class _EpsilonGreedyPolicy:
    """Acts epsilon-greedily and, when ``learn``, performs one DQN step per day."""

    def __init__(self, agent: "DQNAgent", learn: bool):
        self.agent = agent
        self.learn = learn

    def act(self, features: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        agent = self.agent
        eps = agent.epsilon if self.learn else 0.0
        with torch.no_grad():
            greedy = agent.q_net(observations(features)).argmax(dim=1).numpy()
        n, A = features.shape[0], agent.num_actions
        explore = rng.random(n) < eps
        actions = np.where(explore, rng.integers(0, A, size=n), greedy)
        probs = eps / A + (1.0 - eps) * (actions == greedy)
        return actions, probs

    def observe(self, outcome: DayOutcome) -> None:
        if self.learn:
            self.agent.step(outcome)


class DQNAgent:
    """Q-network, target network, replay buffer and epsilon schedule."""

    def __init__(self, observation_size: int, num_actions: int, cfg: DQNConfig, seed: int):
        self.cfg = cfg
        self.num_actions = num_actions
        self.q_net = mlp(observation_size, cfg.hidden_sizes, num_actions)
        seeded_init(self.q_net, seed)
        self.target_net = mlp(observation_size, cfg.hidden_sizes, num_actions)
        self.target_net.load_state_dict(self.q_net.state_dict())
        self.optimiser = torch.optim.Adam(self.q_net.parameters(), lr=cfg.learning_rate)
        self.buffer = ReplayBuffer(cfg.buffer_size, observation_size)
        self.rng = np.random.default_rng(seed)
        self.epsilon = cfg.epsilon_start
        self.steps = 0
        self.updates = 0

    def begin_round(self, num_participants: int) -> _EpsilonGreedyPolicy:
        return _EpsilonGreedyPolicy(self, learn=True)

    def end_round(self, trajectory: CohortTrajectory) -> None:
        return None  # DQN learns during the round

    def evaluation_policy(self) -> _EpsilonGreedyPolicy:
        return _EpsilonGreedyPolicy(self, learn=False)

    def step(self, outcome: DayOutcome) -> None:
        """One algorithm step: store the day's transitions, one gradient step, epsilon and target updates."""
        cfg, rows = self.cfg, outcome.acted
        if rows.any():
            done = outcome.terminated[rows].astype(np.float32)
            self.buffer.add(outcome.features[rows, 1:], outcome.actions[rows], outcome.rewards[rows] * cfg.reward_scale,
                            outcome.next_features[rows, 1:], done)
        if self.buffer.size >= cfg.batch_size and rows.any():
            self._gradient_step(cfg.batch_size * int(rows.sum()))
        self.steps += 1
        self.epsilon = max(cfg.epsilon_end, self.epsilon - cfg.epsilon_decrement)
        if self.steps % cfg.target_update_steps == 0:
            self.target_net.load_state_dict(self.q_net.state_dict())

    def _gradient_step(self, n: int) -> None:
        obs, actions, rewards, next_obs, dones = self.buffer.sample(n, self.rng)
        with torch.no_grad():
            target = rewards + self.cfg.gamma * (1.0 - dones) * self.target_net(next_obs).max(dim=1).values
        q = self.q_net(obs).gather(1, actions[:, None]).squeeze(1)
        loss = F.smooth_l1_loss(q, target)
        self.optimiser.zero_grad()
        loss.backward()
        self.optimiser.step()
        self.updates += 1
