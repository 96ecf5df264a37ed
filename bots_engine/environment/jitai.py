"""JITAI simulator (docs/method.md §1) as array code over a whole cohort.

One :class:`JitaiCohort` holds ``N`` independent participants (a round's cohort, or many
repetitions of it flattened together) and advances all of them by one day per :meth:`step`. The
dynamics themselves are the pure functions of :mod:`.dynamics`; this class only keeps the state
between days.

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

import numpy as np

from ..config import DynamicsConfig
from .dynamics import JitaiState, StepResult, initial_state, observation_size, observe, transition

_STATE_FIELDS = ("context", "prob1", "inferred", "habituation", "disengagement", "steps", "active", "day")


class JitaiCohort:
    """``N`` JITAI participants advanced together, one day per :meth:`step`.

    The state is kept as plain attributes (``context, prob1, inferred, habituation,
    disengagement, steps, active, day``) that a caller may read or set; :meth:`step` hands them to
    :func:`.dynamics.transition` and stores what it returns.
    """

    # set by _set_state (declared here for the type checker; no class attributes are created)
    context: np.ndarray
    prob1: np.ndarray
    inferred: np.ndarray
    habituation: np.ndarray
    disengagement: np.ndarray
    steps: np.ndarray
    active: np.ndarray
    day: int

    def __init__(self, dynamics: DynamicsConfig, num_participants: int, episode_length: int, rng: np.random.Generator):
        if num_participants < 1:
            raise ValueError(f"num_participants must be >= 1, got {num_participants}")
        self.dynamics = dynamics
        self.n = int(num_participants)
        self.episode_length = int(episode_length)
        self.rng = rng
        self.reset()

    # ------------------------------------------------------------------ state
    @property
    def state(self) -> JitaiState:
        return JitaiState(**{k: getattr(self, k) for k in _STATE_FIELDS})

    def _set_state(self, state: JitaiState) -> None:
        for k in _STATE_FIELDS:
            setattr(self, k, getattr(state, k))

    def reset(self) -> np.ndarray:
        self._set_state(initial_state(self.n))
        return self.observe()

    @property
    def observation_size(self) -> int:
        return observation_size(self.dynamics, self.episode_length)

    def observe(self) -> np.ndarray:
        """Observation of every participant, shape ``(N, observation_size)``."""
        return observe(self.state, self.dynamics, self.episode_length)

    @property
    def finished(self) -> bool:
        return self.day >= self.episode_length or not self.active.any()

    # ------------------------------------------------------------------ dynamics
    def step(self, actions: np.ndarray) -> StepResult:
        """Apply one action per participant (ignored for those who already left)."""
        state, result = transition(self.state, actions, self.dynamics, self.rng)
        self._set_state(state)
        return result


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
