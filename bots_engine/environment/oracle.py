"""The optimal ceiling for deterministic JITAI dynamics with the true context observed (docs/method.md §6).

With ``c`` observed, on every day the choice is between no message and the best *correct* message
(generic when ``rho1 >= rho2``, else the one tailored to ``c``): both move ``h`` the same way and
never raise ``d``, while a wrongly tailored message moves ``h`` the same way, earns ``rho3`` and
raises ``d`` - dominated whenever ``rho3 <= max(rho1, rho2)``. Under such policies nobody
disengages (``d`` never rises above its start), so the return is

    sum_t mu_s[c_t] + sum_t m_t (1 - h_{t+1}) rho*,   rho* = max(rho1, rho2),

and the context only adds its expectation (``c_0 = 0``, then Bernoulli(0.5)). The optimum over the
binary message sequences ``m_t`` is found by exact dynamic programming over habituation: the
value-to-go is non-increasing in ``h`` (both branches of the ``h`` dynamics are monotone and the
gain ``(1 - h')`` falls in ``h``), so at each day only the Pareto front of (habituation, reward so far)
pairs can lead to the optimum, and the front is propagated exactly - no grid, no interpolation.
Back-pointers through the fronts give the optimal message sequence itself.

The habituation rule, the gain of a message and the expected baseline come from
:mod:`.dynamics` - the functions the simulator runs - so the oracle and the simulator cannot
drift apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import DynamicsConfig
from .dynamics import (
    INITIAL_DISENGAGEMENT,
    INITIAL_HABITUATION,
    best_correct_gain,
    expected_baseline_total,
    message_value,
    next_habituation,
)


@dataclass(frozen=True)
class OracleResult:
    optimal_return: float | None
    reason: str  # why the optimum is None, or how it was computed
    threshold_policy_return: float | None
    best_threshold: float | None
    # day by day, whether the optimal policy sends the best correct message, and the habituation after that day
    # (None where there is no optimum)
    optimal_messages: tuple[bool, ...] | None = None
    optimal_habituation: tuple[float, ...] | None = None


def _applicable(dynamics: DynamicsConfig) -> str | None:
    if dynamics.variant != "deterministic":
        return "the optimum is computed for deterministic dynamics only"
    if "C" not in dynamics.observed_features:
        return "the optimum is computed with the true context C observed"
    if dynamics.wrong_tailored_reward > max(dynamics.generic_reward, dynamics.tailored_reward):
        return "rho3 > max(rho1, rho2): wrongly tailored messages are not dominated; no exact optimum implemented"
    if dynamics.disengagement_threshold <= INITIAL_DISENGAGEMENT:
        return "disengagement threshold at or below the initial risk: every participant leaves on day 0"
    return None


def optimal_return(dynamics: DynamicsConfig, episode_length: int = 50) -> float | None:
    """Exact optimal expected return, or ``None`` where it is not defined by this method."""
    return oracle(dynamics, episode_length).optimal_return


def oracle(dynamics: DynamicsConfig, episode_length: int = 50) -> OracleResult:
    reason = _applicable(dynamics)
    if reason is not None:
        return OracleResult(None, reason, None, None)
    rho = best_correct_gain(dynamics)
    h = np.array([INITIAL_HABITUATION])
    total = np.array([0.0])
    steps: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # per day and kept state: parent, message sent, h
    for _ in range(episode_length):
        h_msg = next_habituation(h, True, dynamics)
        h_all = np.concatenate([next_habituation(h, False, dynamics), h_msg])
        r_all = np.concatenate([total, total + message_value(h_msg, rho)])
        parent = np.concatenate([np.arange(h.size), np.arange(h.size)])
        sent = np.concatenate([np.zeros(h.size, dtype=bool), np.ones(h.size, dtype=bool)])
        # Pareto front: sort by h ascending (ties: reward descending), keep strict reward records
        order = np.lexsort((-r_all, h_all))
        h_all, r_all = h_all[order], r_all[order]
        best_before = np.maximum.accumulate(np.concatenate([[-np.inf], r_all[:-1]]))
        keep = r_all > best_before + 1e-12 * np.maximum(1.0, np.abs(r_all))
        h, total = h_all[keep], r_all[keep]
        steps.append((parent[order][keep], sent[order][keep], h))
    k = int(np.argmax(total))
    best = float(total[k]) + expected_baseline_total(dynamics, episode_length)
    messages, path = [], []
    for parent, sent, h_day in reversed(steps):
        messages.append(bool(sent[k]))
        path.append(float(h_day[k]))
        k = int(parent[k])
    thr_value, thr = best_threshold_policy(dynamics, episode_length)
    return OracleResult(best, f"exact DP over habituation ({h.size} Pareto states on the last day)", thr_value, thr,
                        tuple(reversed(messages)), tuple(reversed(path)))


def best_threshold_policy(dynamics: DynamicsConfig, episode_length: int = 50,
                          thresholds: np.ndarray | None = None) -> tuple[float, float]:
    """Best return of "send the best correct message iff h < tau" over a grid of tau (all at once)."""
    if thresholds is None:
        thresholds = np.linspace(0.0, 1.0, 2001)
    rho = best_correct_gain(dynamics)
    h = np.full(thresholds.shape, INITIAL_HABITUATION)
    total = np.zeros_like(thresholds)
    for _ in range(episode_length):
        send = h < thresholds
        h_new = next_habituation(h, send, dynamics)
        total += np.where(send, message_value(h_new, rho), 0.0)
        h = h_new
    i = int(np.argmax(total))
    return float(total[i]) + expected_baseline_total(dynamics, episode_length), float(thresholds[i])
