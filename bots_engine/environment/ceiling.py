"""The optimal ceiling of any dynamics: exact where the DP applies, else a Monte Carlo lower bound with its error.

* Deterministic dynamics with the true context ``C`` observed: the exact DP of :mod:`.oracle`
  (standard error 0).
* Otherwise (the stochastic variant, or a policy that sees only the inferred context ``L`` / its
  probability ``P``): the best of two simple policy classes - *habituation thresholds* (each day,
  send the best message iff ``h < tau``, ``tau`` on a grid) and *the deterministic optimum's
  calendar* (send it on the days the exact DP of the deterministic, context-observed counterpart
  sends one) - where the message is the one tailored to the context the policy knows (``C`` if
  observed, else the inferred ``L``) or the generic one. The candidates are compared on
  ``search_participants`` simulated participants each, with common random numbers, and the best is
  evaluated on ``evaluation_participants`` fresh ones: the figure is that mean with its standard
  error, a *lower bound* of the true optimum (for the default dynamics the calendar policy is the
  exact optimum and the best threshold policy reaches 95.3% of it).

:func:`ceiling` says which of the two it is (``method``) so a report can print it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import DynamicsConfig
from .jitai import JitaiCohort
from .oracle import oracle

THRESHOLDS = np.round(np.arange(0.0, 1.0001, 0.025), 4)


@dataclass(frozen=True)
class Ceiling:
    """The best return reachable under some dynamics, in return units (total daily steps)."""

    value: float
    se: float
    method: str  # "exact DP" or how the Monte Carlo lower bound was found
    exact: bool

    def to_dict(self) -> dict:
        return {"value": self.value, "se": self.se, "method": self.method, "exact": self.exact}


def _policy_returns(dynamics: DynamicsConfig, episode_length: int, taus: np.ndarray, generic: np.ndarray,
                    calendar: np.ndarray, participants: int, seed: int) -> np.ndarray:
    """Returns ``(len(taus), participants)`` of each candidate policy; every candidate meets the same draws.

    Candidate ``k`` sends its message on day ``t`` iff ``h < taus[k]`` (``taus[k] >= 0``) or, for
    ``taus[k] < 0``, iff ``calendar[t]``; the message is generic where ``generic[k]``, else tailored.
    """
    k = taus.size
    env = JitaiCohort(dynamics, k * participants, episode_length, np.random.default_rng(seed))
    tau = np.repeat(taus, participants)
    gen = np.repeat(generic, participants)
    use_true = "C" in dynamics.observed_features
    total = np.zeros(k * participants)
    for t in range(episode_length):
        known = env.context if use_true else env.inferred
        message = np.where(gen, 1, known + 2)
        send = np.where(tau >= 0, env.habituation < tau, bool(calendar[t]))
        total += env.step(np.where(send, message, 0)).reward
        if not env.active.any():
            break
    return total.reshape(k, participants)


def ceiling(dynamics: DynamicsConfig, episode_length: int, search_participants: int = 300,
            evaluation_participants: int = 2000, seed: int = 0) -> Ceiling:
    """The optimal ceiling of ``dynamics`` over ``episode_length`` days (see the module docstring)."""
    exact = oracle(dynamics, episode_length)
    if exact.optimal_return is not None:
        return Ceiling(float(exact.optimal_return), 0.0, "exact DP over habituation", True)
    counterpart = dynamics.model_copy(update={"variant": "deterministic", "observed_features": ("C",)})
    plan = oracle(counterpart, episode_length).optimal_messages
    calendar = np.asarray(plan if plan is not None else [False] * episode_length, dtype=bool)
    taus = np.concatenate([THRESHOLDS, [-1.0], THRESHOLDS, [-1.0]])
    generic = np.repeat([False, True], THRESHOLDS.size + 1)
    search = _policy_returns(dynamics, episode_length, taus, generic, calendar, search_participants, seed).mean(axis=1)
    best = int(np.argmax(search))
    fresh = _policy_returns(dynamics, episode_length, taus[best:best + 1], generic[best:best + 1], calendar,
                            evaluation_participants, seed + 1)[0]
    kind = "generic" if generic[best] else ("tailored to C" if "C" in dynamics.observed_features
                                            else "tailored to the inferred context")
    rule = f"iff h < {taus[best]:.3g}" if taus[best] >= 0 else "on the days the deterministic optimum sends one"
    return Ceiling(float(fresh.mean()), float(fresh.std(ddof=1) / np.sqrt(fresh.size)),
                   f"Monte Carlo lower bound ({exact.reason}): the best simple policy, {kind} message {rule}, on "
                   f"{evaluation_participants} fresh participants", False)
