"""REINFORCE in batch form (Williams 1992; docs/method.md §5).

Hyperparameters: :class:`bots_engine.config.ReinforceConfig` (TOML ``[baselines.reinforce]``) -
one hidden layer of 128 units, Adam with learning rate 6e-4, discount 0.99, rewards scaled by 0.01.

Batch form: all participants of a round run in parallel under the current softmax policy
``pi(a | obs)`` (the observation is the configured feature vector without its constant). After the
round the agent takes **one** policy-gradient step: the loss is
``-mean over the round's participant-days of log pi(a_t | s_t) * A_t`` where ``A_t`` is the
discounted return-to-go ``G_t`` standardised over the round (subtracting the round's average is
the baseline "based on the average return of the batch elements"; dividing by its sd keeps the
step size independent of the reward scale). A participant's day of disengagement (reward 0) is part
of the episode; days after it are not. Nothing is learned during a round, so a schedule with more
rounds gives the agent more updates - which is why REINFORCE barely leaves its random start under
a 140-participant budget.
"""

from __future__ import annotations

import numpy as np
import torch

from ..config import ReinforceConfig
from ..study.episode import CohortTrajectory, DayOutcome
from .networks import mlp, observations, sample_categorical, seeded_init


def discounted_returns_to_go(rewards: np.ndarray, gamma: float) -> np.ndarray:
    """``G_t = sum_{k >= t} gamma^(k-t) r_k`` along axis 1 of ``rewards (N, L)``."""
    out = np.zeros_like(rewards, dtype=float)
    running = np.zeros(rewards.shape[0])
    for t in range(rewards.shape[1] - 1, -1, -1):
        running = rewards[:, t] + gamma * running
        out[:, t] = running
    return out


class _SoftmaxPolicy:
    def __init__(self, net: torch.nn.Module):
        self.net = net

    def act(self, features: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        with torch.no_grad():
            probs = torch.softmax(self.net(observations(features)), dim=1).double().numpy()
        actions = sample_categorical(probs, rng)
        return actions, probs[np.arange(len(actions)), actions]

    def observe(self, outcome: DayOutcome) -> None:
        return None


class ReinforceAgent:
    """A softmax policy network updated once per round by the policy gradient."""

    def __init__(self, observation_size: int, num_actions: int, cfg: ReinforceConfig, seed: int):
        self.cfg = cfg
        self.net = mlp(observation_size, [cfg.hidden_size], num_actions)
        seeded_init(self.net, seed)
        self.optimiser = torch.optim.Adam(self.net.parameters(), lr=cfg.learning_rate)
        self.updates = 0

    def begin_round(self, num_participants: int) -> _SoftmaxPolicy:
        return _SoftmaxPolicy(self.net)

    def end_round(self, trajectory: CohortTrajectory) -> None:
        present = trajectory.present
        if not present.any():
            return
        g = discounted_returns_to_go(trajectory.rewards * self.cfg.reward_scale, self.cfg.gamma)[present]
        advantage = g - g.mean()
        if g.size > 1 and g.std() > 1e-8:
            advantage = advantage / g.std()
        obs = observations(trajectory.features[present])
        actions = torch.as_tensor(trajectory.actions[present])
        log_probs = torch.log_softmax(self.net(obs), dim=1).gather(1, actions[:, None]).squeeze(1)
        loss = -(log_probs * torch.as_tensor(advantage, dtype=torch.float32)).mean()
        self.optimiser.zero_grad()
        loss.backward()
        self.optimiser.step()
        self.updates += 1

    def evaluation_policy(self) -> _SoftmaxPolicy:
        return _SoftmaxPolicy(self.net)
