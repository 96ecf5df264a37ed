"""Proximal policy optimisation in batch form (Schulman et al. 2017; docs/method.md §5).

Hyperparameters: :class:`bots_engine.config.PPOConfig` (TOML ``[baselines.ppo]``) - policy with two
hidden layers of 256, critic with three, minibatch 64, Adam with learning rate 1e-3 on both,
horizon 20, clip 0.1, discount 0.99, GAE lambda 0.95, 4 epochs per rollout, critic-loss weight
0.5, rewards scaled by 0.01, advantages standardised per rollout.

Batch form: all participants of a round run in parallel (``N`` parallel environments, as in
CleanRL's vectorised PPO). The rollout is ``horizon`` study days of the whole cohort; after each
rollout - and after the last day of the round, whatever is left - the agent updates on it with
the clipped objective, bootstrapping the value of the day after the rollout for participants who
are still in the study (the end of the episode is a time limit the observation does not show, so
it is bootstrapped too; disengagement is terminal). A minibatch is ``minibatch_size`` days *of every participant*: as for
REINFORCE and DQN, the gradient is averaged across the round's episodes, so a round of 60 takes
as many gradient steps as a round of 1 (``epochs`` per rollout when ``horizon <= minibatch_size``).
The horizon needs updates inside a round (an episode is 50 days); in a real study that means the
phones sync with a server during the round.
"""

from __future__ import annotations

import numpy as np
import torch

from ..config import PPOConfig
from ..study.episode import CohortTrajectory, DayOutcome
from .networks import mlp, observations, sample_categorical, seeded_init


def generalised_advantages(rewards: np.ndarray, values: np.ndarray, dones: np.ndarray, last_values: np.ndarray,
                           gamma: float, lam: float) -> np.ndarray:
    """GAE over a rollout of ``T`` days for ``N`` participants (arrays ``(T, N)``; ``last_values (N,)``).

    ``dones[t]`` means no state follows day ``t``; ``last_values`` is the value after the last day.
    """
    T = rewards.shape[0]
    adv = np.zeros_like(rewards)
    running = np.zeros(rewards.shape[1])
    for t in range(T - 1, -1, -1):
        next_value = last_values if t == T - 1 else values[t + 1]
        alive = 1.0 - dones[t]
        delta = rewards[t] + gamma * alive * next_value - values[t]
        running = delta + gamma * lam * alive * running
        adv[t] = running
    return adv


class _Rollout:
    def __init__(self):
        self.obs, self.actions, self.log_probs, self.values, self.rewards, self.dones, self.valid = ([] for _ in range(7))

    def __len__(self) -> int:
        return len(self.actions)


class _PPOPolicy:
    def __init__(self, agent: "PPOAgent", learn: bool):
        self.agent = agent
        self.learn = learn
        self.rollout = _Rollout()
        self._last_log_probs: np.ndarray | None = None
        self._last_values: np.ndarray | None = None

    def act(self, features: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        obs = observations(features)
        with torch.no_grad():
            probs = torch.softmax(self.agent.actor(obs), dim=1).double().numpy()
            if self.learn:
                self._last_values = self.agent.critic(obs).squeeze(1).double().numpy()
        actions = sample_categorical(probs, rng)
        chosen = probs[np.arange(len(actions)), actions]
        self._last_log_probs = np.log(np.maximum(chosen, 1e-300))
        return actions, chosen

    def observe(self, outcome: DayOutcome) -> None:
        if not self.learn:
            return
        r = self.rollout
        done = outcome.terminated | ~outcome.acted  # disengaged today, or already gone
        r.obs.append(outcome.features[:, 1:].copy())
        r.actions.append(outcome.actions.copy())
        r.log_probs.append(self._last_log_probs)
        r.values.append(self._last_values)
        r.rewards.append(outcome.rewards * self.agent.cfg.reward_scale)
        r.dones.append(done.astype(float))
        r.valid.append(outcome.acted.copy())
        if len(r) >= self.agent.cfg.horizon or outcome.last_day or done.all():
            with torch.no_grad():
                last = self.agent.critic(observations(outcome.next_features)).squeeze(1).double().numpy()
            self.agent.update(r, np.where(done, 0.0, last))
            self.rollout = _Rollout()


class PPOAgent:
    """Actor and critic networks with the clipped-objective update."""

    def __init__(self, observation_size: int, num_actions: int, cfg: PPOConfig, seed: int):
        self.cfg = cfg
        self.actor = mlp(observation_size, cfg.actor_hidden_sizes, num_actions)
        self.critic = mlp(observation_size, cfg.critic_hidden_sizes, 1)
        seeded_init(self.actor, seed)
        seeded_init(self.critic, seed + 1)
        self.optimiser = torch.optim.Adam([*self.actor.parameters(), *self.critic.parameters()], lr=cfg.learning_rate)
        self.rng = np.random.default_rng(seed)
        self.updates = 0

    def begin_round(self, num_participants: int) -> _PPOPolicy:
        return _PPOPolicy(self, learn=True)

    def end_round(self, trajectory: CohortTrajectory) -> None:
        return None  # every rollout, the round's last one included, is learned from in _PPOPolicy.observe

    def evaluation_policy(self) -> _PPOPolicy:
        return _PPOPolicy(self, learn=False)

    def update(self, rollout: _Rollout, last_values: np.ndarray) -> None:
        cfg = self.cfg
        rewards, values, dones = (np.stack(getattr(rollout, k)) for k in ("rewards", "values", "dones"))
        adv = generalised_advantages(rewards, values, dones, last_values, cfg.gamma, cfg.gae_lambda)
        returns = adv + values
        valid = np.stack(rollout.valid)  # (T, N)
        if valid.sum() > 1:
            v = adv[valid]
            adv = (adv - v.mean()) / (v.std() + 1e-8)
        obs = torch.as_tensor(np.stack(rollout.obs), dtype=torch.float32)  # (T, N, obs)
        actions = torch.as_tensor(np.stack(rollout.actions).clip(min=0))
        old_log_probs = torch.as_tensor(np.stack(rollout.log_probs), dtype=torch.float32)
        adv_t = torch.as_tensor(adv, dtype=torch.float32)
        ret_t = torch.as_tensor(returns, dtype=torch.float32)
        valid_t = torch.as_tensor(valid)
        T = valid.shape[0]
        for _ in range(cfg.epochs):
            order = self.rng.permutation(T)
            for start in range(0, T, cfg.minibatch_size):
                # one minibatch = the same days of every participant: the gradient is averaged across
                # the round's episodes, so the number of steps does not grow with the cohort size
                days = torch.as_tensor(order[start:start + cfg.minibatch_size])
                m = valid_t[days]
                if not m.any():
                    continue
                o, a = obs[days][m], actions[days][m]
                log_probs = torch.log_softmax(self.actor(o), dim=1).gather(1, a[:, None]).squeeze(1)
                ratio = torch.exp(log_probs - old_log_probs[days][m])
                adv_mb = adv_t[days][m]
                policy_loss = -torch.min(ratio * adv_mb, torch.clamp(ratio, 1 - cfg.clip, 1 + cfg.clip) * adv_mb).mean()
                value_loss = ((self.critic(o).squeeze(1) - ret_t[days][m]) ** 2).mean()
                loss = policy_loss + cfg.value_coef * value_loss
                self.optimiser.zero_grad()
                loss.backward()
                self.optimiser.step()
        self.updates += 1
