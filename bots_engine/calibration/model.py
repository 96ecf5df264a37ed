"""The JITAI model as the fit sees it: its parameters, the latent states rebuilt from a log, and replays.

Habituation ``h`` and disengagement ``d`` are never read from a log: given the logged actions (and,
for ``d``, whether each message was correct, from the true context) they follow from the
parameters through the same functions the simulator uses (``environment/dynamics.py``:
``next_habituation``, ``next_disengagement``, ``is_correct``), here evaluated for ``G`` parameter
values at once - the parameters are arrays of shape ``(G, 1)`` and the states ``(G, N)``. A day
without a row is a day without a message.

Given ``h'``, a logged step count is linear in the five reward parameters
(:func:`reward_columns`); the day a participant leaves is the first day its ``d'`` reaches the
threshold (:func:`leave_hazard`). :func:`replay` simulates the logged design - the logged actions
and contexts, the participants' own days - in given worlds, for the posterior predictive checks.
Shapes: ``G`` parameter values, ``N`` participants, ``T`` days.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np
from scipy.special import betainc, betaincinv

from ..config import MAX_STEPS, DynamicsConfig
from ..environment import dynamics as dyn
from .data import PanelLog


@dataclass(frozen=True)
class Parameter:
    """One fitted quantity: its name in ``fit.json`` and ``--fix``, its config field (and index), range and part."""

    name: str
    field: str
    index: int | None
    low: float
    high: float
    part: str  # "habituation" (nonlinear in the step counts), "reward" (linear), "noise", "dropout", "context"
    label: str

    def value(self, dynamics: DynamicsConfig) -> float:
        v = getattr(dynamics, self.field)
        return float(v if self.index is None else v[self.index])

    @property
    def unit_range(self) -> bool:
        return self.high <= 1.0


PARAMETERS: tuple[Parameter, ...] = (
    Parameter("habituation_decay", "habituation_decay", None, 0.0, 1.0, "habituation", "habituation decay"),
    Parameter("habituation_increment", "habituation_increment", None, 0.0, 1.0, "habituation",
              "habituation increment"),
    Parameter("baseline_steps[0]", "baseline_steps", 0, 0.0, MAX_STEPS, "reward", "baseline steps, context 0"),
    Parameter("baseline_steps[1]", "baseline_steps", 1, 0.0, MAX_STEPS, "reward", "baseline steps, context 1"),
    Parameter("generic_reward", "generic_reward", None, 0.0, MAX_STEPS, "reward", "gain of a generic message"),
    Parameter("tailored_reward", "tailored_reward", None, 0.0, MAX_STEPS, "reward",
              "gain of a correctly tailored message"),
    Parameter("wrong_tailored_reward", "wrong_tailored_reward", None, 0.0, MAX_STEPS, "reward",
              "gain of a wrongly tailored message"),
    Parameter("step_noise_sd", "step_noise_sd", None, 0.0, MAX_STEPS, "noise", "sd of the step-count noise"),
    Parameter("disengagement_decay", "disengagement_decay", None, 0.0, 1.0, "dropout", "disengagement decay"),
    Parameter("disengagement_increment", "disengagement_increment", None, 0.0, 1.0, "dropout",
              "disengagement increment"),
    Parameter("disengagement_threshold", "disengagement_threshold", None, 1e-3, 1.0, "dropout",
              "disengagement threshold"),
    Parameter("context_noise", "context_noise", None, 0.0, 10.0, "context", "sd of the context feature's noise"),
)
BY_NAME = {p.name: p for p in PARAMETERS}
LINEAR = tuple(p.name for p in PARAMETERS if p.part == "reward")
HABITUATION = ("habituation_decay", "habituation_increment")
DROPOUT = ("disengagement_decay", "disengagement_increment", "disengagement_threshold")
DETERMINISTIC_SLIP = 1e-4  # a deterministic world's leaving rule, softened: each day it gets wrong costs a factor 1e-4


def with_values(dynamics: DynamicsConfig, values: dict[str, float]) -> DynamicsConfig:
    """``dynamics`` with the named parameters set (``baseline_steps[0]`` sets one entry of the pair)."""
    update: dict = {}
    steps = list(dynamics.baseline_steps)
    for name, v in values.items():
        p = BY_NAME[name]
        v = float(min(max(v, p.low), p.high))
        if p.index is None:
            update[p.field] = v
        else:
            steps[p.index] = v
    update["baseline_steps"] = tuple(steps)
    return DynamicsConfig.model_validate({**dynamics.model_dump(), **update})


# ----------------------------------------------------------------------------- the latent states
def habituation_after(action: np.ndarray, decay: np.ndarray, increment: np.ndarray) -> np.ndarray:
    """``h'`` of every day ``(G, N, T)`` for parameter arrays ``(G,)`` and actions ``(N, T)`` (-1: no row)."""
    p: Any = SimpleNamespace(habituation_decay=np.asarray(decay, dtype=float)[:, None],
                             habituation_increment=np.asarray(increment, dtype=float)[:, None])
    g, (n, t) = p.habituation_decay.shape[0], action.shape
    h = np.full((g, n), dyn.INITIAL_HABITUATION)
    out = np.empty((g, n, t))
    for day in range(t):
        h = dyn.next_habituation(h, action[None, :, day] > 0, p)
        out[:, :, day] = h
    return out


LATENT_PATHS = 64  # Monte Carlo paths of the latent noise behind the mean habituation of a stochastic world
_QUANTILE_GRID = 201  # model values v on [0, 1] of the Beta noise's quantile table
_QUANTILE_LEVELS = 256  # probability levels of that table


def latent_noise(dynamics: DynamicsConfig) -> bool:
    """Whether ``h'`` and ``d'`` carry the stochastic variant's noise (a width of 0 leaves them exact)."""
    return dynamics.variant == "stochastic" and (dynamics.stochastic_kind == "beta" or dynamics.stochastic_width > 0)


@functools.lru_cache(maxsize=8)
def _beta_quantiles(concentration: float) -> np.ndarray:
    """``(grid, levels)`` quantiles of ``Beta(k v, k (1-v))`` at the levels' midpoints, for ``v`` on a grid of [0, 1]."""
    m = np.clip(np.linspace(0.0, 1.0, _QUANTILE_GRID), 1e-6, 1 - 1e-6)[:, None]
    u = (np.arange(_QUANTILE_LEVELS) + 0.5) / _QUANTILE_LEVELS
    table = betaincinv(concentration * m, concentration * (1 - m), u[None, :])
    table.flags.writeable = False  # shared by the cache
    return table


def perturb_with(v: np.ndarray, u: np.ndarray, dynamics: DynamicsConfig, table: np.ndarray | None = None) -> np.ndarray:
    """:func:`~bots_engine.environment.dynamics.perturb_unit` driven by given uniforms ``u`` (common random numbers).

    Uniform kind: exactly ``clip(v U(1-a, 1+a))``; Beta kind: the quantile of level ``u`` from a
    table (:func:`_beta_quantiles`), linear in ``v`` between its rows.
    """
    v = np.minimum(np.maximum(v, 0.0), 1.0)
    if dynamics.stochastic_kind == "uniform":
        w = dynamics.stochastic_width
        return np.minimum(v * (1.0 - w + 2.0 * w * u), 1.0)
    q = (_beta_quantiles(dynamics.stochastic_concentration) if table is None else table).ravel()
    pos = v * (_QUANTILE_GRID - 1)
    i0 = np.minimum(pos.astype(np.int64), _QUANTILE_GRID - 2)
    frac = pos - i0
    at = i0 * _QUANTILE_LEVELS + np.minimum((u * _QUANTILE_LEVELS).astype(np.int64), _QUANTILE_LEVELS - 1)
    lo = q[at]
    return lo + (q[at + _QUANTILE_LEVELS] - lo) * frac


def latent_uniforms(days: int, participants: int, paths: int = LATENT_PATHS, seed: int = 0) -> np.ndarray:
    """``(T, paths, N)`` uniforms that drive the latent noise of :func:`habituation_mean_after` (drawn once per fit)."""
    return np.random.default_rng(seed).random((days, paths, participants))


def habituation_mean_after(action: np.ndarray, decay: np.ndarray, increment: np.ndarray,
                           dynamics: DynamicsConfig, uniforms: np.ndarray | None = None,
                           until: np.ndarray | None = None) -> np.ndarray:
    """``E[h']`` of every day ``(G, N, T)`` over the latent noise on ``h``, given the actions ``(N, T)``.

    In a world without that noise it is :func:`habituation_after`. In the stochastic variant the
    deterministic recursion is not the mean: the noise is clipped to [0, 1] and ``h + e_h`` capped
    at 1, so near the cap the mean falls below it (by up to 0.07 in the shipped worlds). The mean is
    taken over simulated noise paths driven by ``uniforms`` (:func:`latent_uniforms`; drawn with
    seed 0 if not given), the same for every parameter value (common random numbers), so it is a
    smooth-enough function of the parameters for the optimiser.

    ``until`` ``(N,)``: the last day each participant's value is needed (e.g. its last logged day);
    later days are not computed (NaN), so a log whose participants leave early costs its logged
    days, not participants x days. The days computed are the same to rounding (1e-15).
    """
    if not latent_noise(dynamics):
        return habituation_after(action, decay, increment)
    n, t = action.shape
    u = latent_uniforms(t, n) if uniforms is None else uniforms
    decay, increment = (np.asarray(v, dtype=float).reshape(-1, 1, 1) for v in (decay, increment))
    out = np.full((decay.shape[0], n, t), np.nan)
    for day, who, hk in _latent_days(action, decay, increment, dynamics, u, until):
        out[:, who, day] = hk.mean(axis=1)  # of a fresh array, as without ``until``: the same sums
    return out


def habituation_paths(action: np.ndarray, decay: float, increment: float, dynamics: DynamicsConfig,
                      uniforms: np.ndarray, until: np.ndarray | None = None) -> np.ndarray:
    """``h'`` of every day on each latent-noise path ``(paths, N, T)``, driven by ``uniforms (T, paths, N)``.

    The paths :func:`habituation_mean_after` averages, for one parameter value: their spread is the
    latent noise's share of the step counts' variance. ``until`` ``(N,)``: as there, the last day
    each participant is needed (later days NaN, not computed).
    """
    by_day = np.full((action.shape[1],) + uniforms.shape[1:], np.nan)  # (T, paths, N)
    one = np.full((1, 1, 1), float(decay)), np.full((1, 1, 1), float(increment))
    for day, who, hk in _latent_days(action, *one, dynamics, uniforms, until):
        by_day[day][:, who] = hk[0]
    return np.moveaxis(by_day, 0, -1)


def _latent_days(action: np.ndarray, decay: np.ndarray, increment: np.ndarray, dynamics: DynamicsConfig,
                 uniforms: np.ndarray, until: np.ndarray | None):
    """Each day's ``(day, participants (k,), h' (G, paths, k))`` of the stochastic variant's latent habituation.

    ``decay``/``increment`` ``(G, 1, 1)``. Only the participants still needed that day (``until``, their
    last day; all days if None) are moved on: sorted so each day's are a prefix, a log whose participants
    leave early costs its logged days, not participants x days.
    """
    n, t = action.shape
    p: Any = SimpleNamespace(habituation_decay=decay, habituation_increment=increment)
    table = _beta_quantiles(dynamics.stochastic_concentration) if dynamics.stochastic_kind == "beta" else None
    last = np.full(n, t - 1) if until is None else np.asarray(until)
    order = np.argsort(-last, kind="stable")  # the participants needed longest first: each day's are a prefix
    live = (last[order][None, :] >= np.arange(t)[:, None]).sum(axis=1)  # (T,) participants still needed
    msg = action[order] > 0
    h = np.full((decay.shape[0], uniforms.shape[1], n), dyn.INITIAL_HABITUATION)
    for day in range(t):
        k = int(live[day])
        if k == 0:
            break
        hk = perturb_with(dyn.next_habituation(h[:, :, :k], msg[None, None, :k, day], p),
                          uniforms[day][None][:, :, order[:k]], dynamics, table)
        h[:, :, :k] = hk
        yield day, order[:k], hk


def disengagement_after(action: np.ndarray, context: np.ndarray, decay: np.ndarray,
                        increment: np.ndarray) -> np.ndarray:
    """``d'`` of every day ``(G, N, T)`` (the day's message judged correct against the logged true context)."""
    p: Any = SimpleNamespace(disengagement_decay=np.asarray(decay, dtype=float)[:, None],
                             disengagement_increment=np.asarray(increment, dtype=float)[:, None])
    g, (n, t) = p.disengagement_decay.shape[0], action.shape
    d = np.full((g, n), dyn.INITIAL_DISENGAGEMENT)
    out = np.empty((g, n, t))
    message = action > 0
    correct = dyn.is_correct(action, context)
    for day in range(t):
        d = dyn.next_disengagement(d, message[None, :, day], correct[None, :, day], p)
        out[:, :, day] = d
    return out


def reward_columns(h_new: np.ndarray, action: np.ndarray, context: np.ndarray) -> np.ndarray:
    """The step count's design ``(..., 5)``: ``[c = 0, c = 1, (1-h') generic, (1-h') right tailored, (1-h') wrong]``.

    ``s' = mu_s[c] + (1 - h') rho_a`` is the columns times ``(mu0, mu1, rho1, rho2, rho3)``;
    ``h_new`` may carry leading parameter dimensions before those of ``action`` and ``context``.
    """
    correct = dyn.is_correct(action, context)
    free = 1.0 - h_new
    tailored = action >= 2
    cols = [np.broadcast_to(context == 0, h_new.shape), np.broadcast_to(context == 1, h_new.shape),
            free * (action == 1), free * (tailored & correct), free * (tailored & ~correct)]
    return np.stack([np.asarray(c, dtype=float) for c in cols], axis=-1)


def leave_hazard(d_new: np.ndarray, threshold: np.ndarray) -> np.ndarray:
    """The deterministic leaving rule ``d' >= threshold``, with a slip of :data:`DETERMINISTIC_SLIP` either way.

    So a log the model nearly explains is unlikely, never impossible, and the likelihood of a
    deterministic log is flat over the parameters that explain it. (In the stochastic variant ``d``
    is latent noise too: :func:`leave_loglik_filtered`.)
    """
    return np.where(np.clip(d_new, 1e-9, 1.0) >= threshold, 1.0 - DETERMINISTIC_SLIP, DETERMINISTIC_SLIP)


# ----------------------------------------------------------------------------- replaying the logged design
@dataclass
class Replay:
    """Simulated logs of the logged design: ``reward (R, N, T)`` (NaN: no step count), ``left (R, N)``,
    ``action``/``context`` ``(R, N, T)`` as run."""

    reward: np.ndarray
    left: np.ndarray
    action: np.ndarray
    context: np.ndarray


def replay(panel: PanelLog, worlds: list[DynamicsConfig], rng: np.random.Generator) -> Replay:
    """Each world of ``worlds`` runs the log's participants over the log's days (``R = len(worlds)``).

    A participant takes its logged action and context on each logged day; on a day the log has no
    row for (after it left in the log, or a gap) the action is drawn from the log's action
    frequencies and the context is a fair coin. A participant is followed to its last logged day,
    or - if it left in the log - possibly longer, up to the episode's end, when it stays in a replay.
    """
    r, (n, t) = len(worlds), panel.action.shape
    col = {name: np.array([getattr(w, name) for w in worlds], dtype=float)[:, None] for name in (
        "habituation_decay", "habituation_increment", "disengagement_decay", "disengagement_increment",
        "disengagement_threshold", "generic_reward", "tailored_reward", "wrong_tailored_reward", "step_noise_sd")}
    mu = np.array([w.baseline_steps for w in worlds], dtype=float)
    p: Any = SimpleNamespace(**col)  # the dynamics functions read these as arrays of worlds
    base = worlds[0]
    stochastic = base.variant == "stochastic"
    freq = np.bincount(panel.action[panel.logged], minlength=dyn.NUM_ACTIONS).astype(float)
    freq = freq / freq.sum() if freq.sum() else np.full(dyn.NUM_ACTIONS, 1.0 / dyn.NUM_ACTIONS)
    end = np.where(panel.left >= 0, t - 1, panel.last)  # a participant that left may go on in a replay
    h = np.full((r, n), dyn.INITIAL_HABITUATION)
    d = np.full((r, n), dyn.INITIAL_DISENGAGEMENT)
    active = np.ones((r, n), dtype=bool)
    reward = np.full((r, n, t), np.nan)
    left = np.full((r, n), -1, dtype=np.int64)
    acts = np.full((r, n, t), -1, dtype=np.int64)
    ctxs = np.full((r, n, t), -1, dtype=np.int64)
    for day in range(t):
        logged = panel.logged[:, day]
        a = np.where(logged[None, :], panel.action[None, :, day], rng.choice(dyn.NUM_ACTIONS, size=(r, n), p=freq))
        if day == 0:
            c = np.where(logged[None, :], panel.context[None, :, day], 0)
        else:
            c = np.where(logged[None, :], panel.context[None, :, day], (rng.random((r, n)) < 0.5).astype(np.int64))
        running = active & (day <= end)[None, :]
        message = a != 0
        correct = dyn.is_correct(a, c)
        h_new = dyn.next_habituation(h, message, p)
        d_new = dyn.next_disengagement(d, message, correct, p)
        if stochastic:
            h_new = dyn.perturb_unit(h_new, base, rng)
            d_new = dyn.perturb_unit(d_new, base, rng)
        gain = np.select([a == 1, correct & (a >= 2), a >= 2],
                         [np.broadcast_to(p.generic_reward, a.shape), np.broadcast_to(p.tailored_reward, a.shape),
                          np.broadcast_to(p.wrong_tailored_reward, a.shape)], 0.0)
        s = np.where(c == 1, mu[:, 1:2], mu[:, 0:1]) + dyn.message_value(h_new, gain)
        if stochastic:
            noisy = p.step_noise_sd[:, 0] > 0
            if noisy.any():
                s = np.where(noisy[:, None], dyn.gamma_around(s, np.maximum(p.step_noise_sd, 1e-12), rng), s)
        leaving = running & (d_new >= p.disengagement_threshold)
        stays = running & ~leaving
        reward[:, :, day] = np.where(stays, s, np.nan)
        left = np.where(leaving, day, left)
        acts[:, :, day] = np.where(running, a, -1)
        ctxs[:, :, day] = np.where(running, c, -1)
        h = np.where(running, h_new, h)
        d = np.where(running, d_new, d)
        active = active & ~leaving
    return Replay(reward, left, acts, ctxs)


# ----------------------------------------------------------------------------- leaving in the stochastic variant
HMM_BINS = 51  # bins of d on [0, 1] for the forward filter


def perturbation_cdf(v: np.ndarray, x: np.ndarray, dynamics: DynamicsConfig) -> np.ndarray:
    """``P(d' <= x)`` when the day's model value is ``v``: the stochastic variant's noise on ``d'``, clipped to [0, 1]."""
    v = np.asarray(v, dtype=float)
    x = np.asarray(x, dtype=float)
    if dynamics.stochastic_kind == "beta":
        k = dynamics.stochastic_concentration
        m = np.clip(v, 1e-6, 1 - 1e-6)
        out = betainc(k * m, k * (1 - m), np.clip(x, 0.0, 1.0))
    else:
        a = max(dynamics.stochastic_width, 1e-9)
        with np.errstate(divide="ignore", invalid="ignore"):
            out = np.clip((x / np.maximum(v, 1e-12) - (1.0 - a)) / (2.0 * a), 0.0, 1.0)
        out = np.where(v <= 0, (x >= 0).astype(float), out)
    return np.where(x >= 1.0, 1.0, out)


_CDF_GRID = 8001  # rows of the Beta kind's table of P(d' <= edge), on a grid of logit(v)
_LOGIT_END = float(np.log((1 - 1e-6) / 1e-6))  # the Beta kind's v is clipped to [1e-6, 1 - 1e-6]


@functools.lru_cache(maxsize=8)
def _edge_cdf_table(concentration: float, bins: int) -> np.ndarray:
    """``(_CDF_GRID, bins + 1)``: ``P(d' <= j / bins)`` under ``Beta(k v, k (1-v))`` for ``v`` on a grid of ``logit(v)``
    over the clipped range (fine where the distribution is narrow, near 0 and 1)."""
    z = np.linspace(-_LOGIT_END, _LOGIT_END, _CDF_GRID)[:, None]
    m = 1.0 / (1.0 + np.exp(-z))
    table = betainc(concentration * m, concentration * (1 - m), np.linspace(0.0, 1.0, bins + 1)[None, :])
    table.flags.writeable = False  # shared by the cache
    return table


def _cdf_at_edges(v: np.ndarray, bins: int, dynamics: DynamicsConfig) -> np.ndarray:
    """``P(d' <= j / bins)`` ``(..., bins + 1)`` for model values ``v (...)``: exact for the uniform kind, the
    Beta kind's from :func:`_edge_cdf_table`, linear in ``logit(v)`` between its rows."""
    edges = np.linspace(0.0, 1.0, bins + 1)
    if dynamics.stochastic_kind != "beta":
        out = perturbation_cdf(v[..., None], edges, dynamics)
    else:
        table = _edge_cdf_table(dynamics.stochastic_concentration, bins)
        m = np.clip(v, 1e-6, 1 - 1e-6)
        pos = (np.log(m / (1 - m)) + _LOGIT_END) * ((_CDF_GRID - 1) / (2 * _LOGIT_END))
        i0 = np.clip(pos.astype(np.int64), 0, _CDF_GRID - 2)
        frac = (pos - i0)[..., None]
        out = table[i0] * (1.0 - frac) + table[i0 + 1] * frac
    out[..., -1] = 1.0
    return out


def leave_kernels(decay: np.ndarray, increment: np.ndarray, threshold: np.ndarray, dynamics: DynamicsConfig,
                  bins: int = HMM_BINS) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(centres (G, K), stay (G, 3, K, K), leave (G, 3, K), live (G, K))`` for ``G`` parameter values ``(G,)``
    and the day's classes no message / correct / wrong; ``K = bins + 1`` states.

    A participant still in the study has its ``d`` in ``[0, threshold)``: the states are the bins
    ``[j / bins, (j + 1) / bins)`` below the threshold and the part bin ``[m / bins, threshold)`` it cuts
    (``m = floor(threshold * bins)``; a bin cut by the threshold must not put the mass just below it at a
    centre as likely to leave as not); ``live`` marks them, the rest hold no mass. The bins are the
    same for every threshold, so the Beta kind's chances of landing in them come from one table.
    ``stay[g, c, k, j]``: from ``d`` at the centre of state ``k``, the chance that ``d'`` lands in
    state ``j``; ``leave[g, c, k]``: that it reaches the threshold.
    """
    decay, increment, threshold = (np.atleast_1d(np.asarray(v, dtype=float)) for v in (decay, increment, threshold))
    g, k = threshold.size, bins + 1
    top = np.minimum(threshold, 1.0)
    m = np.minimum(np.floor(top * bins).astype(np.int64), bins)  # the full bins below the threshold
    j = np.arange(k)[None, :]
    lower = j / bins
    live = (j < m[:, None]) | ((j == m[:, None]) & (top[:, None] > m[:, None] / bins))
    upper = np.where(j < m[:, None], (j + 1) / bins, top[:, None])
    centres = np.where(live, 0.5 * (lower + upper), lower)
    p: Any = SimpleNamespace(disengagement_decay=decay[:, None], disengagement_increment=increment[:, None])
    at_top = (threshold >= 1.0)[:, None]
    stay = np.empty((g, 3, k, k))
    leave = np.empty((g, 3, k))
    for c, (message, correct) in enumerate(((False, False), (True, True), (True, False))):
        v = dyn.next_disengagement(centres, np.full(k, message), np.full(k, correct), p)  # (G, K)
        cdf = _cdf_at_edges(v, bins, dynamics)  # (G, K, bins + 1) at the fixed edges
        below = perturbation_cdf(v, np.broadcast_to(top[:, None], v.shape), dynamics)  # P(d' < threshold)
        at_one = 1.0 - perturbation_cdf(v, np.full_like(v, 1.0 - 1e-12), dynamics)  # the clip puts mass at 1
        below = np.where(at_top, 1.0 - at_one, below)
        # the CDF at each state's upper end: the full bins' edges, the threshold for the part bin
        upto = np.where(j[:, None, :] < m[:, None, None], np.concatenate([cdf[:, :, 1:], cdf[:, :, -1:]], axis=2),
                        below[:, :, None])
        upto = np.minimum(np.where(live[:, None, :], upto, below[:, :, None]), below[:, :, None])
        start = np.concatenate([np.zeros((g, k, 1)), upto[:, :, :-1]], axis=2)  # the first bin holds d' = 0 too
        stay[:, c] = np.where(live[:, None, :], upto - start, 0.0)
        leave[:, c] = np.clip(1.0 - below, 0.0, 1.0)
    return centres, np.clip(stay, 0.0, 1.0), leave, live


def initial_belief(centres: np.ndarray, live: np.ndarray) -> np.ndarray:
    """The day-0 ``d`` as weights on the live states' centres ``(G, K)``: split between the two around it,
    keeping its mean."""
    g, k = centres.shape
    out = np.zeros((g, k))
    rows = np.arange(g)
    d0 = dyn.INITIAL_DISENGAGEMENT
    count = live.sum(axis=1)
    j = (live & (centres < d0)).sum(axis=1)
    edge = (j <= 0) | (j >= count)
    out[rows[edge], np.clip(j[edge], 0, count[edge] - 1)] = 1.0
    inner = rows[~edge]
    ji = j[~edge]
    lo, hi = centres[inner, ji - 1], centres[inner, ji]
    frac = (d0 - lo) / (hi - lo)
    out[inner, ji - 1], out[inner, ji] = 1.0 - frac, frac
    return out


FILTER_CELLS = 2_000_000  # parameter values x participants x bins the filter holds at once


def leave_loglik_filtered(day_class: np.ndarray, stay_mask: np.ndarray, leave_mask: np.ndarray, decay: np.ndarray,
                          increment: np.ndarray, threshold: np.ndarray, dynamics: DynamicsConfig,
                          bins: int = HMM_BINS) -> np.ndarray:
    """The log-likelihood ``(G,)`` of the leaving days with ``d`` latent, for ``G`` parameter values ``(G,)``:
    a forward filter over ``bins`` bins of ``d``, all values at once.

    ``day_class (N, T)``: 0 no message, 1 a correct one, 2 a wrong one; ``stay_mask`` the days a
    participant was in and stayed, ``leave_mask`` the day it left.
    """
    decay, increment, threshold = np.broadcast_arrays(*(np.atleast_1d(np.asarray(v, dtype=float))
                                                        for v in (decay, increment, threshold)))
    n, t = day_class.shape
    chunk = max(1, FILTER_CELLS // max(1, n * (bins + 1)))
    out = np.empty(decay.size)
    days = [day for day in range(t) if stay_mask[:, day].any() or leave_mask[:, day].any()]
    for start in range(0, decay.size, chunk):
        part = slice(start, start + chunk)
        centres, stay, leave, live = leave_kernels(decay[part], increment[part], threshold[part], dynamics, bins)
        g, k = centres.shape
        alpha = np.repeat(initial_belief(centres, live)[:, None, :], n, axis=1)  # (g, N, K)
        total = np.zeros(g)
        for day in days:
            s, lv = stay_mask[:, day], leave_mask[:, day]
            cls = day_class[:, day]
            if lv.any():
                idx = np.flatnonzero(lv)
                p_leave = np.einsum("gnk,gnk->gn", alpha[:, idx], leave[:, cls[idx]])
                total += np.log(np.maximum(p_leave, 1e-300)).sum(axis=1)
            if s.any():  # only the participants still in the study move on (one who left is done with)
                for c in range(3):
                    idx = np.flatnonzero(s & (cls == c))
                    if idx.size:
                        nxt = np.matmul(alpha[:, idx], stay[:, c])  # (g, r, K)
                        mass = nxt.sum(axis=2)
                        total += np.log(np.maximum(mass, 1e-300)).sum(axis=1)
                        alpha[:, idx] = nxt / np.maximum(mass, 1e-300)[:, :, None]
        out[part] = total
    return out
