"""The JITAI dynamics (docs/method.md §1) written once, as pure functions over arrays of participants.

In the style of Gymnasium's functional ``phys2d`` environments: the parameters are one frozen
object (:class:`~bots_engine.config.DynamicsConfig`), the state of ``N`` participants is a plain
record of arrays (:class:`JitaiState`), and every function maps arrays to new arrays - nothing is
changed in place, and random draws come from the generator passed in, in a fixed order. The
simulator (:mod:`.jitai`, and through it the Gymnasium environment), the exact DP oracle and the
threshold-policy evaluation (:mod:`.oracle`) all call these functions, so a change of dynamics is
made here once; a test holds that the simulator and the oracle agree day by day.

One day with action ``a`` uses the current ``c, h, d``::

    h' = (1-dh) h                       if a == 0 else min(1, h + eh)       next_habituation
    d' = d if a == 0;  (1-dd) d if correct;  min(1, d + ed) otherwise       next_disengagement
    s' = mu_s[c] + (1-h') rho_a                                             message_gain, step_count
    reward = s', or 0 on the day d' >= D_threshold (the participant leaves)

then the next context is drawn (:func:`draw_context`). A message is *correct* when ``a == 1`` or
``a == c + 2``; ``rho_a`` is ``rho1`` (generic), ``rho2`` (correctly tailored), ``rho3`` (wrongly
tailored) or 0 (no message). Shapes: every array is ``(N,)``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..config import NUM_ACTIONS, DynamicsConfig
from ..features import get_feature

INITIAL_HABITUATION = 0.1
INITIAL_DISENGAGEMENT = 0.1
INITIAL_STEPS = 0.1
PERFECT_INFERENCE_SIGMA = 0.1


@dataclass(frozen=True)
class JitaiState:
    """The state of ``N`` participants on day ``day`` (arrays of shape ``(N,)``)."""

    context: np.ndarray  # true context c (int)
    prob1: np.ndarray  # p1, the probability of context 1 given the context feature
    inferred: np.ndarray  # l = argmax p (int)
    habituation: np.ndarray  # h
    disengagement: np.ndarray  # d
    steps: np.ndarray  # s, the last step count
    active: np.ndarray  # still in the study (bool)
    day: int = 0

    @property
    def n(self) -> int:
        return int(self.context.shape[0])


@dataclass
class StepResult:
    """What one day did to each participant (arrays of shape ``(N,)``)."""

    reward: np.ndarray
    disengaged: np.ndarray  # left on this step (reward 0)
    acted: np.ndarray  # was still in the study when the action was taken
    habituation: np.ndarray  # h' after the step
    disengagement: np.ndarray  # d' after the step
    context: np.ndarray  # the context c the action was applied in


def initial_state(n: int) -> JitaiState:
    """Day 0: ``c = 0, p = [0.5, 0.5], l = 0, h = 0.1, d = 0.1, s = 0.1``, everybody active."""
    return JitaiState(context=np.zeros(n, dtype=np.int64), prob1=np.full(n, 0.5), inferred=np.zeros(n, dtype=np.int64),
                      habituation=np.full(n, INITIAL_HABITUATION), disengagement=np.full(n, INITIAL_DISENGAGEMENT),
                      steps=np.full(n, INITIAL_STEPS), active=np.ones(n, dtype=bool), day=0)


def observation_size(params: DynamicsConfig, episode_length: int) -> int:
    return len(params.observed_features) + (episode_length if params.day_one_hot else 0)


def observe(state: JitaiState, params: DynamicsConfig, episode_length: int) -> np.ndarray:
    """The observed features of every participant, ``(N, observation_size)``, in the configured order.

    Each column is its feature's :attr:`~bots_engine.features.Feature.value` of ``state``; the
    one-hot day vector, when configured, follows.
    """
    n = state.n
    obs = np.empty((n, observation_size(params, episode_length)))
    k = len(params.observed_features)
    for j, name in enumerate(params.observed_features):
        obs[:, j] = get_feature(name).value(state)
    if params.day_one_hot:
        obs[:, k:] = 0.0
        if state.day < episode_length:
            obs[:, k + state.day] = 1.0
    return obs


# ----------------------------------------------------------------------------- the day's transition, piece by piece
def is_correct(actions: np.ndarray, context: np.ndarray) -> np.ndarray:
    """A message is correct when it is generic or tailored to the true context."""
    return (actions == 1) | (actions == context + 2)


def next_habituation(h: np.ndarray, message, params: DynamicsConfig) -> np.ndarray:
    """``h'``: up by ``eh`` (capped at 1) after a message, down by the factor ``1 - dh`` without one."""
    return np.where(message, np.minimum(1.0, h + params.habituation_increment), (1.0 - params.habituation_decay) * h)


def next_disengagement(d: np.ndarray, message, correct, params: DynamicsConfig) -> np.ndarray:
    """``d'``: unchanged without a message, down by ``1 - dd`` after a correct one, up by ``ed`` after a wrong one."""
    return np.where(~np.asarray(message), d, np.where(correct, (1.0 - params.disengagement_decay) * d,
                                                      np.minimum(1.0, d + params.disengagement_increment)))


def message_gain(actions: np.ndarray, correct: np.ndarray, params: DynamicsConfig) -> np.ndarray:
    """``rho_a``: generic ``rho1``, correctly tailored ``rho2``, wrongly tailored ``rho3``, no message 0."""
    return np.select([actions == 1, correct & (actions >= 2), actions >= 2],
                     [params.generic_reward, params.tailored_reward, params.wrong_tailored_reward], 0.0)


def best_correct_gain(params: DynamicsConfig) -> float:
    """The gain of the best correct message: generic or correctly tailored, whichever is larger."""
    return max(params.generic_reward, params.tailored_reward)


def message_value(h_new: np.ndarray, gain) -> np.ndarray:
    """The part of the step count a message adds: ``(1 - h') rho``."""
    return (1.0 - h_new) * gain


def step_count(h_new: np.ndarray, gain: np.ndarray, context: np.ndarray, params: DynamicsConfig) -> np.ndarray:
    """``s' = mu_s[c] + (1 - h') rho_a`` (before the stochastic variant's noise)."""
    return np.asarray(params.baseline_steps)[context] + message_value(h_new, gain)


def expected_baseline_total(params: DynamicsConfig, episode_length: int) -> float:
    """Expected sum of ``mu_s[c_t]`` over an episode: ``c_0 = 0``, then ``c_t ~ Bernoulli(0.5)``."""
    mu0, mu1 = params.baseline_steps
    return mu0 + (episode_length - 1) * 0.5 * (mu0 + mu1)


# ----------------------------------------------------------------------------- the stochastic variant
def perturb_unit(v: np.ndarray, params: DynamicsConfig, rng: np.random.Generator) -> np.ndarray:
    """``h'`` or ``d'`` drawn around ``v``: uniform on ``v [1-a, 1+a]`` or ``Beta(k v, k (1-v))``, clipped to [0, 1]."""
    if params.stochastic_kind == "uniform":
        w = params.stochastic_width
        out = v * rng.uniform(1.0 - w, 1.0 + w, size=v.shape)
    else:
        k = params.stochastic_concentration
        m = np.clip(v, 1e-6, 1 - 1e-6)
        out = rng.beta(k * m, k * (1 - m))
    return np.clip(out, 0.0, 1.0)


def gamma_around(mean: np.ndarray, sd: float, rng: np.random.Generator) -> np.ndarray:
    """A Gamma draw with mean ``mean`` and standard deviation ``sd`` (0 where the mean is 0)."""
    m = np.maximum(mean, 1e-9)
    shape = (m / sd) ** 2
    scale = sd**2 / m
    return np.where(mean > 0, rng.gamma(shape, scale), 0.0)


# ----------------------------------------------------------------------------- one whole day
def draw_context(state: JitaiState, params: DynamicsConfig, rng: np.random.Generator) -> JitaiState:
    """The next day's context of the active participants: ``c' ~ Bernoulli(0.5)``, ``x ~ N(c', sigma^2)``.

    For ``sigma > 0.1``, ``p ∝ 0.5 φ((x - [0, 1]) / sigma)`` (a logistic in ``x``) and ``l = argmax p``;
    for ``sigma <= 0.1`` the context is inferred perfectly. Participants who left keep theirs.
    """
    n, sigma = state.n, params.context_noise
    c_next = (rng.random(n) < 0.5).astype(np.int64)
    x = c_next + sigma * rng.standard_normal(n)
    if sigma <= PERFECT_INFERENCE_SIGMA:
        p1 = c_next.astype(float)
    else:
        logit = (x - 0.5) / sigma**2
        p1 = 1.0 / (1.0 + np.exp(-np.clip(logit, -700, 700)))
    keep = ~state.active
    return replace(state, context=np.where(keep, state.context, c_next), prob1=np.where(keep, state.prob1, p1),
                   inferred=np.where(keep, state.inferred, (p1 > 0.5).astype(np.int64)))


def transition(state: JitaiState, actions: np.ndarray, params: DynamicsConfig,
               rng: np.random.Generator) -> tuple[JitaiState, StepResult]:
    """One day for every participant: apply ``actions (N,)`` (ignored for those who already left), then draw the context.

    Random draws, in this order: the stochastic variant's ``h'``, ``d'`` and ``s'`` noise, then the
    next context (:func:`draw_context`).
    """
    a = np.asarray(actions, dtype=np.int64)
    if a.shape != (state.n,):
        raise ValueError(f"actions must have shape ({state.n},), got {a.shape}")
    if ((a < 0) | (a >= NUM_ACTIONS)).any():
        raise ValueError(f"actions must be in 0..{NUM_ACTIONS - 1}")
    c, h, d = state.context, state.habituation, state.disengagement
    acted = state.active.copy()
    message = a != 0
    correct = is_correct(a, c)
    h_new = next_habituation(h, message, params)
    d_new = next_disengagement(d, message, correct, params)
    stochastic = params.variant == "stochastic"
    if stochastic:
        h_new = perturb_unit(h_new, params, rng)
        d_new = perturb_unit(d_new, params, rng)
    s_new = step_count(h_new, message_gain(a, correct, params), c, params)
    if stochastic and params.step_noise_sd > 0:
        s_new = gamma_around(s_new, params.step_noise_sd, rng)
    left = acted & (d_new >= params.disengagement_threshold)
    reward = np.where(acted & ~left, s_new, 0.0)
    # participants who already left keep their state
    after = replace(state, habituation=np.where(acted, h_new, h), disengagement=np.where(acted, d_new, d),
                    steps=np.where(acted, s_new, state.steps), active=acted & ~left, day=state.day + 1)
    result = StepResult(reward=reward, disengaged=left, acted=acted, habituation=after.habituation.copy(),
                        disengagement=after.disengagement.copy(), context=c.copy())
    return draw_context(after, params, rng), result
