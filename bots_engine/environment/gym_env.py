"""Gymnasium environments: one JITAI participant, and the toy MDPs.

``JitaiEnv`` wraps a one-participant :class:`~bots_engine.environment.jitai.JitaiCohort`.

* Action space: ``Discrete(4)`` - 0 no message, 1 generic, 2 tailored to context 0, 3 tailored to 1.
* Observation: ``Box(float32)`` with the configured features in order (``C`` true context, ``P``
  probability of context 1, ``L`` inferred context, ``H`` habituation, ``D`` disengagement risk,
  ``S`` step count, ``T`` day parity; their bounds are the rows of ``bots_engine.features.FEATURES``)
  and, if configured, a one-hot day vector.
* Reward: the step count ``s'`` of the day (0 on the day the participant disengages).
* Termination: disengagement, ``d' >= D_threshold``. Truncation: after ``episode_length`` days.
* ``info``: true context, habituation, disengagement after the step.

``ToyMDPEnv`` exposes a toy MDP with ``Discrete(S)`` observations (the state) and ``Discrete(2)``
actions; it truncates after 100 steps and never terminates.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ..config import NUM_ACTIONS, DynamicsConfig
from ..features import get_feature
from .jitai import JitaiCohort
from .toy_mdps import EPISODE_LENGTH, ToyMDPCohort, toy_mdp


class JitaiEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, dynamics: DynamicsConfig | None = None, episode_length: int = 50):
        self.dynamics = dynamics or DynamicsConfig()
        self.episode_length = int(episode_length)
        feats = self.dynamics.observed_features
        day = [1.0] * self.episode_length if self.dynamics.day_one_hot else []  # the one-hot day vector: 0 or 1
        low = [get_feature(f).low for f in feats] + [0.0] * len(day)
        high = [get_feature(f).high for f in feats] + day
        self.observation_space = spaces.Box(low=np.array(low, dtype=np.float32), high=np.array(high, dtype=np.float32),
                                            dtype=np.float32)
        self.action_space = spaces.Discrete(NUM_ACTIONS)
        self._cohort: JitaiCohort | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._cohort = JitaiCohort(self.dynamics, 1, self.episode_length, self.np_random)
        return self._cohort.observe()[0].astype(np.float32), {}

    def step(self, action):
        if self._cohort is None:
            raise RuntimeError("call reset() before step()")
        res = self._cohort.step(np.array([int(action)]))
        obs = self._cohort.observe()[0].astype(np.float32)
        terminated = bool(res.disengaged[0])
        truncated = (not terminated) and self._cohort.day >= self.episode_length
        info = {"context": int(res.context[0]), "habituation": float(res.habituation[0]),
                "disengagement": float(res.disengagement[0])}
        return obs, float(res.reward[0]), terminated, truncated, info


class ToyMDPEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, number: int = 1, episode_length: int = EPISODE_LENGTH):
        self.mdp = toy_mdp(number)
        self.episode_length = episode_length
        self.observation_space = spaces.Discrete(self.mdp.num_states)
        self.action_space = spaces.Discrete(self.mdp.num_actions)
        self._cohort: ToyMDPCohort | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._cohort = ToyMDPCohort(self.mdp, 1, self.np_random, self.episode_length)
        return int(self._cohort.state[0]), {}

    def step(self, action):
        if self._cohort is None:
            raise RuntimeError("call reset() before step()")
        reward = float(self._cohort.step(np.array([int(action)]))[0])
        truncated = self._cohort.day >= self.episode_length
        return int(self._cohort.state[0]), reward, False, truncated, {}
