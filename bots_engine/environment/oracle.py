"""The optimal ceiling for deterministic JITAI dynamics with the true context observed (SPEC section 8).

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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import DynamicsConfig
from .jitai import INITIAL_DISENGAGEMENT, INITIAL_HABITUATION


@dataclass(frozen=True)
class OracleResult:
    optimal_return: float | None
    reason: str  # why the optimum is None, or how it was computed
    threshold_policy_return: float | None
    best_threshold: float | None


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


def _baseline_total(dynamics: DynamicsConfig, episode_length: int) -> float:
    mu0, mu1 = dynamics.baseline_steps
    return mu0 + (episode_length - 1) * 0.5 * (mu0 + mu1)


def optimal_return(dynamics: DynamicsConfig, episode_length: int = 50) -> float | None:
    """Exact optimal expected return, or ``None`` where it is not defined by this method."""
    return oracle(dynamics, episode_length).optimal_return


def oracle(dynamics: DynamicsConfig, episode_length: int = 50) -> OracleResult:
    reason = _applicable(dynamics)
    if reason is not None:
        return OracleResult(None, reason, None, None)
    rho = max(dynamics.generic_reward, dynamics.tailored_reward)
    dh, eh = dynamics.habituation_decay, dynamics.habituation_increment
    h = np.array([INITIAL_HABITUATION])
    total = np.array([0.0])
    for _ in range(episode_length):
        h_msg = np.minimum(1.0, h + eh)
        h_all = np.concatenate([(1.0 - dh) * h, h_msg])
        r_all = np.concatenate([total, total + (1.0 - h_msg) * rho])
        # Pareto front: sort by h ascending (ties: reward descending), keep strict reward records
        order = np.lexsort((-r_all, h_all))
        h_all, r_all = h_all[order], r_all[order]
        best_before = np.maximum.accumulate(np.concatenate([[-np.inf], r_all[:-1]]))
        keep = r_all > best_before + 1e-12 * np.maximum(1.0, np.abs(r_all))
        h, total = h_all[keep], r_all[keep]
    best = float(total.max()) + _baseline_total(dynamics, episode_length)
    thr_value, thr = best_threshold_policy(dynamics, episode_length)
    return OracleResult(best, f"exact DP over habituation ({h.size} Pareto states on the last day)", thr_value, thr)


def best_threshold_policy(dynamics: DynamicsConfig, episode_length: int = 50,
                          thresholds: np.ndarray | None = None) -> tuple[float, float]:
    """Best return of "send the best correct message iff h < tau" over a grid of tau (all at once)."""
    if thresholds is None:
        thresholds = np.linspace(0.0, 1.0, 2001)
    rho = max(dynamics.generic_reward, dynamics.tailored_reward)
    dh, eh = dynamics.habituation_decay, dynamics.habituation_increment
    h = np.full(thresholds.shape, INITIAL_HABITUATION)
    total = np.zeros_like(thresholds)
    for _ in range(episode_length):
        send = h < thresholds
        h_new = np.where(send, np.minimum(1.0, h + eh), (1.0 - dh) * h)
        total += np.where(send, (1.0 - h_new) * rho, 0.0)
        h = h_new
    i = int(np.argmax(total))
    return float(total[i]) + _baseline_total(dynamics, episode_length), float(thresholds[i])
