"""JITAI simulator (SPEC section 2) as array code over a whole cohort.

One :class:`JitaiCohort` holds ``N`` independent participants (a round's cohort, or many
repetitions of it flattened together) and advances all of them by one day per :meth:`step`.

State per participant: true context ``c`` in {0,1}; context probabilities ``p = [p0, p1]``;
inferred context ``l``; habituation ``h``; disengagement risk ``d``; step count ``s``; day ``t``.
Start: ``c=0, p=[0.5,0.5], l=0, h=0.1, d=0.1, s=0.1, t=0``.

Action space: ``{0, 1, 2, 3}`` - 0 no message, 1 generic message, 2 message tailored to context 0,
3 message tailored to context 1. A message is *correct* when ``a == 1`` or ``a == c + 2``.

Step with action ``a`` uses the current ``c, h, d``::

    h' = (1-dh) h                       if a == 0 else min(1, h + eh)
    d' = d if a == 0;  (1-dd) d if correct;  min(1, d + ed) otherwise
    s' = mu_s[c] (+ (1-h') rho1 | rho2 | rho3 for generic | correct tailored | wrong tailored)
    reward = s'

then the next context is drawn, ``c' ~ Bernoulli(0.5)``, ``x ~ N(c', sigma^2)``; for
``sigma > 0.1`` ``p ∝ 0.5 phi((x - [0, 1]) / sigma)`` and ``l = argmax p``; for ``sigma <= 0.1``
the context is inferred perfectly (``p`` one-hot at ``c'``).

Termination: the participant disengages when ``d' >= D_threshold``; that step's reward is 0 and the
episode ends. Truncation: after ``L`` daily steps.

Observation: the configured subset, in order, of ``C`` (true context), ``P`` (p1), ``L``
(inferred context), ``H``, ``D``, ``S`` (step count), ``T`` (day parity), optionally followed by a
one-hot day-of-study vector of length ``L``.

Stochastic variant: ``h'`` and ``d'`` are drawn around their deterministic values - uniform on
``v·[1-a, 1+a]`` or ``Beta(κ v, κ (1-v))`` - and ``s'`` from a Gamma with mean ``s'`` and standard
deviation ``sigma_s``; all clipped to their ranges.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import NUM_ACTIONS, DynamicsConfig

INITIAL_HABITUATION = 0.1
INITIAL_DISENGAGEMENT = 0.1
INITIAL_STEPS = 0.1
PERFECT_INFERENCE_SIGMA = 0.1


@dataclass
class StepResult:
    """What one day did to each participant (arrays of shape ``(N,)``)."""

    reward: np.ndarray
    disengaged: np.ndarray  # left on this step (reward 0)
    acted: np.ndarray  # was still in the study when the action was taken
    habituation: np.ndarray  # h' after the step
    disengagement: np.ndarray  # d' after the step
    context: np.ndarray  # the context c the action was applied in


class JitaiCohort:
    """``N`` JITAI participants advanced together, one day per :meth:`step`."""

    def __init__(self, dynamics: DynamicsConfig, num_participants: int, episode_length: int, rng: np.random.Generator):
        if num_participants < 1:
            raise ValueError(f"num_participants must be >= 1, got {num_participants}")
        self.dynamics = dynamics
        self.n = int(num_participants)
        self.episode_length = int(episode_length)
        self.rng = rng
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> np.ndarray:
        n = self.n
        self.context = np.zeros(n, dtype=np.int64)
        self.prob1 = np.full(n, 0.5)
        self.inferred = np.zeros(n, dtype=np.int64)
        self.habituation = np.full(n, INITIAL_HABITUATION)
        self.disengagement = np.full(n, INITIAL_DISENGAGEMENT)
        self.steps = np.full(n, INITIAL_STEPS)
        self.day = 0
        self.active = np.ones(n, dtype=bool)
        return self.observe()

    @property
    def observation_size(self) -> int:
        extra = self.episode_length if self.dynamics.day_one_hot else 0
        return len(self.dynamics.observed_features) + extra

    def observe(self) -> np.ndarray:
        """Observation of every participant, shape ``(N, observation_size)``."""
        columns = {
            "C": self.context,
            "P": self.prob1,
            "L": self.inferred,
            "H": self.habituation,
            "D": self.disengagement,
            "S": self.steps,
            "T": np.full(self.n, self.day % 2),
        }
        obs = np.empty((self.n, self.observation_size))
        k = len(self.dynamics.observed_features)
        for j, name in enumerate(self.dynamics.observed_features):
            obs[:, j] = columns[name]
        if self.dynamics.day_one_hot:
            obs[:, k:] = 0.0
            if self.day < self.episode_length:
                obs[:, k + self.day] = 1.0
        return obs

    @property
    def finished(self) -> bool:
        return self.day >= self.episode_length or not self.active.any()

    # ------------------------------------------------------------------ dynamics
    def step(self, actions: np.ndarray) -> StepResult:
        """Apply one action per participant (ignored for those who already left)."""
        dyn = self.dynamics
        a = np.asarray(actions, dtype=np.int64)
        if a.shape != (self.n,):
            raise ValueError(f"actions must have shape ({self.n},), got {a.shape}")
        if ((a < 0) | (a >= NUM_ACTIONS)).any():
            raise ValueError(f"actions must be in 0..{NUM_ACTIONS - 1}")
        c, h, d = self.context, self.habituation, self.disengagement
        acted = self.active.copy()
        message = a != 0
        correct = (a == 1) | (a == c + 2)

        h_new = np.where(message, np.minimum(1.0, h + dyn.habituation_increment), (1.0 - dyn.habituation_decay) * h)
        d_new = np.where(~message, d, np.where(correct, (1.0 - dyn.disengagement_decay) * d,
                                                np.minimum(1.0, d + dyn.disengagement_increment)))
        if dyn.variant == "stochastic":
            h_new = self._perturb_unit(h_new)
            d_new = self._perturb_unit(d_new)
        gain = np.select([a == 1, correct & (a >= 2), a >= 2], [dyn.generic_reward, dyn.tailored_reward,
                                                                dyn.wrong_tailored_reward], 0.0)
        base = np.asarray(dyn.baseline_steps)[c]
        s_new = base + (1.0 - h_new) * gain
        if dyn.variant == "stochastic" and dyn.step_noise_sd > 0:
            s_new = self._gamma_around(s_new, dyn.step_noise_sd)

        left = acted & (d_new >= dyn.disengagement_threshold)
        reward = np.where(acted & ~left, s_new, 0.0)

        # participants who already left keep their state
        self.habituation = np.where(acted, h_new, h)
        self.disengagement = np.where(acted, d_new, d)
        self.steps = np.where(acted, s_new, self.steps)
        result = StepResult(reward=reward, disengaged=left, acted=acted, habituation=self.habituation.copy(),
                            disengagement=self.disengagement.copy(), context=c.copy())
        self.active = acted & ~left
        self.day += 1
        self._draw_context()
        return result

    def _draw_context(self) -> None:
        rng, sigma = self.rng, self.dynamics.context_noise
        c_next = (rng.random(self.n) < 0.5).astype(np.int64)
        x = c_next + sigma * rng.standard_normal(self.n)
        if sigma <= PERFECT_INFERENCE_SIGMA:
            p1 = c_next.astype(float)
        else:
            # p ∝ 0.5 φ((x - k)/σ), k in {0, 1}; the ratio reduces to a logistic in x
            logit = (x - 0.5) / sigma**2
            p1 = 1.0 / (1.0 + np.exp(-np.clip(logit, -700, 700)))
        keep = ~self.active
        self.context = np.where(keep, self.context, c_next)
        self.prob1 = np.where(keep, self.prob1, p1)
        self.inferred = np.where(keep, self.inferred, (p1 > 0.5).astype(np.int64))

    def _perturb_unit(self, v: np.ndarray) -> np.ndarray:
        dyn, rng = self.dynamics, self.rng
        if dyn.stochastic_kind == "uniform":
            w = dyn.stochastic_width
            out = v * rng.uniform(1.0 - w, 1.0 + w, size=v.shape)
        else:
            k = dyn.stochastic_concentration
            m = np.clip(v, 1e-6, 1 - 1e-6)
            out = rng.beta(k * m, k * (1 - m))
        return np.clip(out, 0.0, 1.0)

    def _gamma_around(self, mean: np.ndarray, sd: float) -> np.ndarray:
        m = np.maximum(mean, 1e-9)
        shape = (m / sd) ** 2
        scale = sd**2 / m
        return np.where(mean > 0, self.rng.gamma(shape, scale), 0.0)


def simulate_fixed_actions(dynamics: DynamicsConfig, actions: list[int] | np.ndarray, episode_length: int | None = None,
                           seed: int = 0) -> list[dict]:
    """One participant under a fixed action sequence; one dict per day (used by ``bots simulate``).

    The sequence length sets the episode length unless ``episode_length`` is given (then the
    sequence must be at least that long).
    """
    actions = np.asarray(list(actions), dtype=np.int64)
    length = len(actions) if episode_length is None else int(episode_length)
    if len(actions) < length:
        raise ValueError(f"need {length} actions, got {len(actions)}")
    env = JitaiCohort(dynamics, 1, length, np.random.default_rng(seed))
    rows = []
    for t in range(length):
        before = dict(context=int(env.context[0]), p1=float(env.prob1[0]), inferred=int(env.inferred[0]),
                      habituation=float(env.habituation[0]), disengagement=float(env.disengagement[0]))
        res = env.step(actions[t:t + 1])
        rows.append(dict(day=t, action=int(actions[t]), **before, habituation_after=float(res.habituation[0]),
                         disengagement_after=float(res.disengagement[0]), reward=float(res.reward[0]),
                         disengaged=bool(res.disengaged[0])))
        if not env.active[0]:
            break
    return rows
