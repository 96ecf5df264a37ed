"""Posterior predictive checks: does the log look like the fitted world running the logged design?

The fitted world's draws (:meth:`.fit.Fit.draws`) each replay the log's design (:func:`.model.replay`:
the logged actions and contexts, the participants' own days), and seven summaries of each replay are
set beside the log's:

* ``action_context`` - the mean step count of each action in each context;
* ``by_day`` - the mean step count on each day of the episode (the trace of habituation);
* ``day_of_week`` - the mean step count on each weekday (day modulo 7: a weekly rhythm);
* ``engaged`` - the share of participants still in the study on each day;
* ``returns`` - the deciles of the participants' returns;
* ``spread`` - how much participants' mean residuals (step count less the fitted model's) differ,
  over message days and over days with a correctly tailored message: the sign of
  gains or baselines that vary between participants;
* ``residual_sd`` - the sd of the residuals of each action: a day without a message varies by the
  step noise alone, a message day by the latent habituation too, so gains that differ between
  participants (which the fit can only take for noise) show as message days noisier than the
  fitted world makes them, or days without a message quieter.

Each summary's discrepancy is the sum over its entries of ``(log - replay mean)^2 / replay
variance`` (for the two that are standard deviations, of ``log(1 + sd)``: :data:`LOG_SCALE`; an
entry whose replays are too heavy-tailed to rank against is left out: :data:`HEAVY_TAIL`); its
p-value is the share of replays whose own discrepancy (against the other replays) is at least the
log's. The verdict is ``misfit`` when any p-value is below 0.05 / 7 (Bonferroni), else ``fits``.
Posterior predictive p-values are conservative; the false-alarm rate on logs from inside the model
family and the detection rate on logs from outside it are measured by
``benchmarks/fit_recovery.py``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from ..environment.dynamics import is_correct
from .data import PanelLog
from .fit import Fit
from .model import replay

FAMILIES: dict[str, str] = {
    "action_context": "mean step count by action and context",
    "by_day": "mean step count by day",
    "day_of_week": "mean step count by day of the week",
    "engaged": "share of participants still in the study, by day",
    "returns": "deciles of the participants' returns",
    "spread": "spread of the participants' mean residuals",
    "residual_sd": "sd of the residuals by action",
}
ALPHA = 0.05
# The summaries that are standard deviations are compared on the scale log(1 + sd), where their spread across
# replays is nearly symmetric: a Gamma step noise around a baseline of a few steps makes the quiet days' sd very
# skewed (most replays near 0, a few large), and on the natural scale those few would swamp the discrepancy and
# hide, say, message days far quieter than the fitted world makes them. Near 0 the scale is the natural one.
LOG_SCALE = ("spread", "residual_sd")
# An entry whose replays are heavy-tailed beyond this excess kurtosis (on its compared scale) is left out of its
# summary's discrepancy: days whose mean is near 0 steps with a Gamma noise of a few steps are mostly 0 and rarely
# in the hundreds, and such an entry ranks the log by the few replays that drew a large value rather than by the
# entries that carry the evidence. The screen reads the replays only, never the log, so the p-value stays valid.
HEAVY_TAIL = 10.0
REPLICATES = 300  # the smallest p-value is 1 / 301, below the Bonferroni level 0.05 / 7


@dataclass
class Check:
    """One summary: the log's values, the replays' mean and 95% band, the p-value and whether it flags a misfit."""

    name: str
    label: str
    observed: np.ndarray
    expected: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    p_value: float
    flag: bool

    def to_dict(self) -> dict:
        def num(a: np.ndarray) -> list:
            return [None if not np.isfinite(v) else float(v) for v in np.ravel(a)]

        return {"label": self.label, "p_value": self.p_value, "misfit": self.flag, "observed": num(self.observed),
                "expected": num(self.expected), "lo95": num(self.lo), "hi95": num(self.hi)}


def summaries(reward: np.ndarray, left: np.ndarray, action: np.ndarray, context: np.ndarray,
              fitted_mean: np.ndarray, last: np.ndarray) -> dict[str, np.ndarray]:
    """The seven summaries of one log (``reward (N, T)``, NaN where no step count; ``left (N,)``, -1: stayed;
    ``last (N,)`` the last day a participant that stayed was followed)."""
    n, t = reward.shape
    obs = ~np.isnan(reward)
    out = {}
    cells = []
    for a in range(4):
        for c in range(2):
            m = obs & (action == a) & (context == c)
            cells.append(reward[m].mean() if m.any() else np.nan)
    out["action_context"] = np.array(cells)
    with np.errstate(invalid="ignore"):
        counts = obs.sum(axis=0)
        out["by_day"] = np.where(counts > 0, np.nansum(reward, axis=0) / np.maximum(counts, 1), np.nan)
        week = np.arange(t) % 7
        out["day_of_week"] = np.array([reward[:, week == k][obs[:, week == k]].mean() if obs[:, week == k].any()
                                       else np.nan for k in range(7)])
    days = np.arange(t)[None, :]
    in_study = (left[:, None] < 0) | (days < left[:, None])
    followed = days <= np.where(left >= 0, t - 1, last)[:, None]  # one who left counts as gone to the end
    out["engaged"] = (in_study & followed).sum(axis=0) / np.maximum(followed.sum(axis=0), 1)
    returns = np.nansum(reward, axis=1)
    out["returns"] = np.quantile(returns, np.linspace(0.05, 0.95, 10))
    both = obs & ~np.isnan(fitted_mean)
    spread = []
    for days in (both & (action >= 1), both & (action >= 2) & is_correct(action, context)):
        k = days.sum(axis=1)
        resid = np.where(days, reward - np.nan_to_num(fitted_mean), 0.0).sum(axis=1) / np.maximum(k, 1)
        spread.append(np.std(resid[k >= 5]) if (k >= 5).sum() >= 3 else np.nan)
    out["spread"] = np.array(spread)
    day_resid = reward - fitted_mean
    out["residual_sd"] = np.array([np.std(day_resid[both & (action == a)]) if (both & (action == a)).sum() >= 3
                                   else np.nan for a in range(4)])
    return out


def posterior_predictive(fit: Fit, replicates: int = REPLICATES, seed: int | None = None) -> dict[str, Check]:
    """The checks of ``fit`` against ``replicates`` replays of its log in its draws."""
    if replicates < 3:
        raise ValueError(f"replicates must be at least 3, got {replicates}")
    panel: PanelLog = fit.panel
    seed = fit.seed + 2 if seed is None else seed
    worlds = fit.draws(replicates, seed=seed)
    rep = replay(panel, worlds, np.random.default_rng(seed))
    observed = summaries(panel.reward, panel.left, panel.action, panel.context, fit.fitted_mean, panel.last)
    end = np.where(panel.left >= 0, panel.days - 1, panel.last)  # how long a replay follows each participant
    sims = [summaries(rep.reward[r], rep.left[r], rep.action[r], rep.context[r], fit.fitted_mean, end)
            for r in range(replicates)]
    checks = {}
    warnings.filterwarnings("ignore", message="(All-NaN slice|Mean of empty slice)", category=RuntimeWarning)
    for name, label in FAMILIES.items():
        s_obs = observed[name]
        s_rep = np.stack([s[name] for s in sims])
        p = _p_value(np.log1p(s_obs), np.log1p(s_rep)) if name in LOG_SCALE else _p_value(s_obs, s_rep)
        with np.errstate(invalid="ignore"):
            lo, hi = np.nanquantile(s_rep, [0.025, 0.975], axis=0) if np.isfinite(s_rep).any() else (s_obs, s_obs)
        checks[name] = Check(name, label, s_obs, np.nanmean(s_rep, axis=0), lo, hi, p,
                             bool(p < ALPHA / len(FAMILIES)))
    return checks


def verdict(checks: dict[str, Check]) -> str:
    return "misfit" if any(c.flag for c in checks.values()) else "fits"


def _p_value(s_obs: np.ndarray, s_rep: np.ndarray) -> float:
    """Share of replays at least as far from the others as the log is from all of them (1 + count) / (1 + R)."""
    r = s_rep.shape[0]
    keep = np.isfinite(s_obs) & np.all(np.isfinite(s_rep), axis=0)
    if not keep.any() or r < 3:
        return 1.0
    xs = s_rep[:, keep]
    centred = xs - xs.mean(axis=0)
    m2 = (centred**2).mean(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        excess = np.where(m2 > 0, (centred**4).mean(axis=0) / np.maximum(m2, 1e-300) ** 2 - 3.0, 0.0)
    steady = excess <= HEAVY_TAIL
    if not steady.any():
        return 1.0
    x, xs = s_obs[keep][steady], xs[:, steady]
    mean, var = xs.mean(axis=0), xs.var(axis=0, ddof=1)
    scale = np.maximum(np.abs(mean), 1.0)
    var = np.maximum(var, (1e-6 * scale) ** 2)
    d_obs = float(np.sum((x - mean) ** 2 / var))
    if np.all(np.abs(x - mean) <= 1e-6 * scale):  # the log and the replays agree to round-off: nothing to rank
        return 1.0
    d_rep = np.empty(r)
    for i in range(r):  # each replay against the others
        others = np.delete(xs, i, axis=0)
        v = np.maximum(others.var(axis=0, ddof=1), (1e-6 * scale) ** 2)
        d_rep[i] = np.sum((xs[i] - others.mean(axis=0)) ** 2 / v)
    return float((1 + np.sum(d_rep >= d_obs)) / (1 + r))
