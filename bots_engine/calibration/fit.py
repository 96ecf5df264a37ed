"""Estimate the JITAI parameters from a decision log, with 95% intervals and what the data cannot pin down.

The likelihood conditions on the logged actions: a policy that saw only logged features (any
round - MRT, Sobol or BO) chose them from what the log holds, so their probabilities factor out
and the logged probability is not needed. Two parts, fitted apart because they share no parameter:

* **Step counts** (habituation decay and increment; baseline per context; generic, correctly and
  wrongly tailored gains). Given the habituation parameters, the mean of the latent ``h'`` follows
  from the actions (:mod:`.model`: the noise-free recursion in the deterministic variant, a Monte
  Carlo mean over the latent noise in the stochastic one) and a step count's mean is linear in the
  other five, so the fit is nonlinear least squares by variable projection: a grid over the two
  habituation parameters, each point's five gains by least squares, then Nelder-Mead from the five
  best points. Where the world has latent noise, a second pass polishes that by generalised least
  squares in the covariance the first pass implies for each participant's days (:class:`_Working`:
  the latent noise persists from day to day). Intervals are Wald intervals with the cluster-robust
  (participant) sandwich covariance, corrected for leverage as the jackknife is (CR3), and ``t`` quantiles on ``N - 1``
  degrees of freedom - robust to the within-participant correlation that the stochastic variant's
  latent noise leaves in the residuals. The noise sd of the stochastic variant solves a weighted
  moment equation: the residuals' expected weighted sum of squares is what the latent noise leaves
  (its covariance within each participant, from simulated paths of ``h'`` at the estimate, through
  the fit's residual maker) plus the step-noise variance times a known factor; each day
  weighs by the inverse variance of its squared residual, so the very skewed quiet days weigh
  little (:class:`_NoiseEquation`). Its interval: participant-clustered, with the fitted
  parameters' influence, on the log of the variance.
* **Leaving** (disengagement decay, increment and threshold): each participant's day of leaving
  (or its last day, if it stayed). Deterministic variant: the set of values the rule ``d' >= D``
  explains every leaving day with (the threshold's interval exactly, for each decay and increment
  of a grid); the interval is the set's extent and the draws are uniform on it. Stochastic variant:
  the forward filter of :func:`.model.leave_loglik_filtered`; its modes are searched globally (a
  coarse grid over the valid ranges, then Nelder-Mead from its best local maxima); the estimate is
  the maximum and the interval the profile likelihood's (:func:`_profile_extent`); the draws come
  from the flat-prior posterior, by adaptive importance sampling from a mixture with a component
  per mode. (The posterior's own quantiles covered the truth in 78-88% of logs in the shipped
  worlds, whose threshold of 0.99 sits at the end of a long ridge of the likelihood: a flat prior
  puts most of its mass along the ridge, away from that end. The profile intervals cover 0.92-1.00
  there, ``benchmarks/fit_recovery.py``.)
* **Context noise**, where the log has the sensed context ``P`` or ``L``: :func:`context_noise`.

A parameter is **identified** when its 95% interval is narrower than half its valid range (for the
[0, 1] parameters) or than twice its estimate, at least 10 steps (for step counts), and the data
carry information on it at all (a gain of a message never sent is not identified). A parameter
that is not identified keeps the config's value in the fitted world and is reported as such (the
leaving parameters excepted: they explain the leaving days together, so the world takes all three
at the fit's point); a
strong trade-off between two parameters (correlation beyond 0.99) is named.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import linalg, ndimage, optimize, stats
from scipy.special import gammaln

from ..config import DynamicsConfig
from ..environment.dynamics import PERFECT_INFERENCE_SIGMA, is_correct
from .data import PanelLog, check_enough
from .model import (
    BY_NAME,
    DROPOUT,
    HABITUATION,
    HMM_BINS,
    LATENT_PATHS,
    LINEAR,
    PARAMETERS,
    disengagement_after,
    habituation_after,
    habituation_mean_after,
    habituation_paths,
    latent_noise,
    latent_uniforms,
    leave_hazard,
    leave_loglik_filtered,
    reward_columns,
    with_values,
)

STEP_SCALE_FLOOR = 10.0  # steps: an interval of a step-count parameter this narrow is identified, whatever its estimate
TRADE_OFF = 0.99
MIN_SENSED = 20  # days with a sensed context the context-noise fit needs
ROUND_OFF = 1e-6  # the least half-width of a step-count interval, relative to 1 + |estimate|
MAX_CELLS = 4_000_000  # parameter values x observed days evaluated at once (memory)
POSTERIOR_SAMPLES = 4000
GRID = 31  # grid points per habituation parameter before Nelder-Mead
STARTS = 5  # Nelder-Mead starts, from the best grid points
SEARCH_GRID = 13  # grid points per free leaving parameter of the stochastic variant's global search
SEARCH_BINS = 21  # bins of d in the search's filter (the fit's own filter has HMM_BINS)
SEARCH_ROWS = 6000  # a log with more participant-days searches on participants drawn to hold about this many
SEARCH_STARTS = 3  # Nelder-Mead starts, from the search grid's best local maxima
ANCHORED = 0.3  # the share of each round's proposals drawn around the modes themselves
MODE_GAP = 10.0  # a mode this far (log-likelihood) below the best gets no component of the proposal
ROUNDS = 4  # rounds of the adaptive importance sampler
PROFILE_DROP = 0.5 * 3.841459  # half the 95% point of chi-square(1): the profile likelihood's interval
PUSH_ROUNDS = 5  # rounds of pushing each end of a leaving parameter's profile interval outward
PUSH_DRAWS = 24  # steps tried per end and round
LARGE_PUSH_DRAWS = 12  # the same, for a log of more than SEARCH_ROWS participant-days
LARGE_ESS = 250  # a log that large stops sampling after two rounds once the effective sample size reaches this
PROPOSALS = 600  # importance-sampling proposals of the stochastic variant's leaving posterior


@dataclass
class Estimate:
    """One parameter's estimate and 95% interval; ``identified`` False when the data cannot pin it down."""

    name: str
    estimate: float
    lo95: float
    hi95: float
    identified: bool
    fixed: bool = False
    note: str = ""

    def to_dict(self) -> dict:
        return {"estimate": self.estimate, "lo95": self.lo95, "hi95": self.hi95, "identified": self.identified,
                "fixed": self.fixed, **({"note": self.note} if self.note else {})}


@dataclass
class Fit:
    """A fitted log: the estimates, the fitted world, and what the draws and checks need."""

    estimates: dict[str, Estimate]
    dynamics: DynamicsConfig  # the fitted world: identified estimates, the config's values elsewhere
    base: DynamicsConfig  # the config's dynamics
    panel: PanelLog
    reward_names: tuple[str, ...]  # the free step-count parameters, in the order of ``reward_mean`` / ``reward_cov``
    reward_mean: np.ndarray
    reward_cov: np.ndarray
    noise: tuple[float, float]  # the step-noise sd and its standard error (0, 0 in a deterministic world)
    dropout_names: tuple[str, ...]
    dropout_samples: np.ndarray  # (M, len(dropout_names)) posterior draws of the free leaving parameters
    fitted_mean: np.ndarray  # (N, T) the model's step count at the estimate (NaN where nothing was logged)
    residual_sd: float
    notes: list[str] = field(default_factory=list)
    seed: int = 0

    def draws(self, k: int, seed: int | None = None) -> list[DynamicsConfig]:
        """``k`` worlds drawn from the fit's uncertainty: the step-count parameters from their normal
        approximation, the noise sd from its, the leaving parameters from their posterior; parameters
        the data cannot pin down keep the config's value, except the leaving ones, drawn over the
        range the data allow."""
        rng = np.random.default_rng(self.seed + 1 if seed is None else seed)
        out = []
        ident = [n for n in self.reward_names if self.estimates[n].identified]
        idx = [self.reward_names.index(n) for n in ident]
        cov = self.reward_cov[np.ix_(idx, idx)] if idx else np.zeros((0, 0))
        mean = self.reward_mean[idx]
        for _ in range(int(k)):
            values: dict[str, float] = {}
            if idx:
                values.update(dict(zip(ident, rng.multivariate_normal(mean, cov, method="eigh"))))
            s, se = self.noise
            if self.dynamics.variant == "stochastic" and not self.estimates["step_noise_sd"].fixed:
                values["step_noise_sd"] = max(0.0, s + se * rng.standard_normal())
            e = self.estimates.get("context_noise")
            if e is not None and e.identified and not e.fixed and e.hi95 > e.lo95:
                values["context_noise"] = max(0.0, e.estimate + (e.hi95 - e.lo95) / 3.92 * rng.standard_normal())
            if self.dropout_names:
                row = self.dropout_samples[rng.integers(len(self.dropout_samples))]
                values.update(dict(zip(self.dropout_names, row)))
            out.append(with_values(self.dynamics, values))
        return out


# ----------------------------------------------------------------------------- the step counts
class _StepCounts:
    """The step-count part of the fit over the observed days of a panel."""

    def __init__(self, panel: PanelLog, fixed: dict[str, float], dynamics: DynamicsConfig, seed: int = 0):
        self.dynamics = dynamics
        # the latent noise's uniforms, drawn once: every evaluation of the mean habituation reuses them
        self.uniforms = latent_uniforms(panel.days, panel.n, seed=seed) if latent_noise(dynamics) else None
        self.mask = panel.observed
        self.rows = np.nonzero(self.mask)[0]  # participant of each observed day
        days = np.arange(self.mask.shape[1])
        self.until = np.where(self.mask.any(axis=1), np.where(self.mask, days, -1).max(axis=1), -1)  # last one
        self.y = panel.reward[self.mask]
        self.action, self.context = panel.action, panel.context
        self.a_obs, self.c_obs = panel.action[self.mask], panel.context[self.mask]
        self.fixed = fixed
        self.free_h = [n for n in HABITUATION if n not in fixed]
        self.free_lin = [i for i, n in enumerate(LINEAR) if n not in fixed]
        self.fixed_lin = [i for i, n in enumerate(LINEAR) if n in fixed]
        self.fixed_lin_values = np.array([fixed[LINEAR[i]] for i in self.fixed_lin])
        self.working: _Working | None = None  # the weighted pass's working covariance; None: ordinary least squares

    def h_values(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(decay (G,), increment (G,))`` from free values ``x (G, len(free_h))`` and the fixed ones."""
        g = x.shape[0]
        cols = {n: x[:, j] for j, n in enumerate(self.free_h)}
        return tuple(cols.get(n, np.full(g, self.fixed.get(n, 0.0))) for n in HABITUATION)  # type: ignore[return-value]

    def columns(self, x: np.ndarray, exact: bool = True) -> np.ndarray:
        """The design ``(G, n, 5)`` at free habituation values ``x (G, d)``: with ``E[h']`` over the latent
        noise (:func:`.model.habituation_mean_after`), or with the noise-free recursion if not ``exact``."""
        decay, inc = self.h_values(x)
        if exact:
            h = habituation_mean_after(self.action, decay, inc, self.dynamics, self.uniforms, self.until)[:, self.mask]
        else:
            h = habituation_after(self.action, decay, inc)[:, self.mask]
        return reward_columns(h, self.a_obs, self.c_obs)  # (G, n, 5)

    def profile(self, x: np.ndarray, exact: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """``(rss (G,), gains (G, free linear))`` with the free gains at their least-squares values (generalised
        least squares in :attr:`working` once :meth:`reweigh` has set it)."""
        rss, gains = [], []
        paths = LATENT_PATHS if exact and latent_noise(self.dynamics) else 1
        step = max(1, MAX_CELLS // max(1, self.y.size * 5 * paths))
        for start in range(0, x.shape[0], step):
            X = self.columns(x[start:start + step], exact)
            target = np.broadcast_to(self.y - (X[..., self.fixed_lin] @ self.fixed_lin_values if self.fixed_lin
                                               else 0.0), X.shape[:2])
            Xf = X[..., self.free_lin]
            if self.working is not None:  # generalised least squares: each participant's days whitened
                target, Xf = self.working.whiten(target), self.working.whiten(Xf)
            if not self.free_lin:
                rss.append(np.sum(target**2, axis=-1))
                gains.append(np.zeros((X.shape[0], 0)))
                continue
            A = np.einsum("gnk,gnl->gkl", Xf, Xf)
            b = np.einsum("gnk,gn->gk", Xf, target)
            beta = np.einsum("gkl,gl->gk", np.linalg.pinv(A, rcond=1e-12), b)
            resid = target - np.einsum("gnk,gk->gn", Xf, beta)
            rss.append(np.sum(resid**2, axis=-1))
            gains.append(beta)
        return np.concatenate(rss), np.concatenate(gains)

    def full_gains(self, beta: np.ndarray) -> np.ndarray:
        """All five linear parameters ``(5,)``: the free ones ``beta`` and the fixed values."""
        full = np.zeros(len(LINEAR))
        full[self.free_lin] = beta
        full[self.fixed_lin] = self.fixed_lin_values
        return full

    def mean(self, x: np.ndarray, beta: np.ndarray) -> np.ndarray:
        """The model's step counts ``(n,)`` at free habituation values ``x (d,)`` and free gains ``beta``."""
        return self.columns(x[None])[0] @ self.full_gains(beta)

    def solve(self) -> tuple[np.ndarray, np.ndarray]:
        """The least-squares ``(free habituation values, free gains)``."""
        d = len(self.free_h)
        if d == 0:
            x = np.zeros(0)
            return x, self.profile(x[None])[1][0]
        grid_1d = np.linspace(0.0, 1.0, GRID if d == 2 else 4 * GRID)
        grid = np.stack(np.meshgrid(*[grid_1d] * d, indexing="ij"), axis=-1).reshape(-1, d)
        rss, _ = self.profile(grid, exact=False)  # the grid on the noise-free recursion: only the starts

        # the cap h' <= 1 makes the surface kinked, with several basins: Nelder-Mead from the best grid
        # points to a coarse tolerance, then the best of them polished
        scale = 1.0 + float(rss.min())
        found = [self._descend(start, 1e-4, 1e-7 * scale) for start in grid[np.argsort(rss)[:STARTS]]]
        best_x, best_f = min(found, key=lambda r: r[1])
        polished = self._descend(best_x, *self._polish(scale))
        if polished[1] <= best_f:
            best_x, best_f = polished
        return best_x, self.profile(best_x[None])[1][0]

    def reweigh(self, working: _Working, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The generalised least-squares ``(free habituation values, free gains)`` in ``working``, polished from
        ``start``."""
        self.working = working
        if not self.free_h:
            return start, self.profile(start[None])[1][0]
        x, _ = self._descend(start, *self._polish(1.0 + float(self.profile(start[None])[0][0])))
        return x, self.profile(x[None])[1][0]

    def _polish(self, scale: float) -> tuple[float, float]:
        return (1e-6, 1e-10 * scale) if latent_noise(self.dynamics) else (1e-9, 1e-12 * scale)

    def _descend(self, start: np.ndarray, xatol: float, fatol: float) -> tuple[np.ndarray, float]:
        d = len(self.free_h)
        res = optimize.minimize(lambda v: float(self.profile(np.clip(v, 0.0, 1.0)[None])[0][0]), start,
                                method="Nelder-Mead", bounds=[(0.0, 1.0)] * d,
                                options={"xatol": xatol, "fatol": fatol, "maxiter": 2000})
        return np.clip(res.x, 0.0, 1.0), float(res.fun)

    def jacobian(self, x: np.ndarray, beta: np.ndarray) -> np.ndarray:
        """``(n, p)`` derivatives of the step counts in the free parameters (habituation by central differences)."""
        cols = []
        for j in range(x.size):
            step = 1e-6
            up, down = x.copy(), x.copy()
            up[j], down[j] = min(1.0, x[j] + step), max(0.0, x[j] - step)
            cols.append((self.mean(up, beta) - self.mean(down, beta)) / (up[j] - down[j]))
        X = self.columns(x[None])[0]
        return np.column_stack(cols + [X[:, i] for i in self.free_lin]) if cols or self.free_lin else np.zeros(
            (self.y.size, 0))


def _identified_in_data(J: np.ndarray) -> np.ndarray:
    """Which columns of ``J`` the data inform: not zero, and not in a direction the data leave free."""
    p = J.shape[1]
    norms = np.linalg.norm(J, axis=0)
    ok = norms > 1e-12 * (1.0 + norms.max(initial=0.0))
    if p == 0 or not ok.any():
        return ok
    Js = J[:, ok] / norms[ok]
    _, s, vt = np.linalg.svd(Js, full_matrices=False)
    weak = s < 1e-7 * s[0]
    free = np.zeros(ok.sum(), dtype=bool)
    if weak.any():
        free = np.any(np.abs(vt[weak]) > 0.1, axis=0)
    out = ok.copy()
    out[np.flatnonzero(ok)[free]] = False
    return out


def _wide(name: str, lo: float, hi: float, estimate: float) -> bool:
    p = BY_NAME[name]
    if p.part == "context":  # the context noise: an interval wider than the estimate itself
        return (hi - lo) > max(estimate, PERFECT_INFERENCE_SIGMA)
    span = (p.high - p.low) if p.unit_range else 2.0 * max(abs(estimate), STEP_SCALE_FLOOR)
    return (hi - lo) > 0.5 * span


# ----------------------------------------------------------------------------- the context noise
LOGIT_CAP = 34.5  # |logit p| beyond this is stored as p = 0 or 1 exactly: such a row says only that it is beyond


def context_noise(panel: PanelLog) -> Estimate:
    """The sd of the context feature's noise from the sensed context the log holds, beside the true one.

    The model (docs/method.md §1): ``x ~ N(c, sigma^2)``, ``p1 = logistic((x - 1/2) / sigma^2)``,
    ``l = [p1 > 1/2]``, for ``sigma > 0.1`` (below, inference is perfect: ``p1 = c``). Each day but the
    first (the start, ``p1 = 1/2``, is not sensed) is an independent draw, so the likelihood is exact:

    * with ``P``: ``logit p1 ~ N((c - 1/2) tau, tau)``, ``tau = 1 / sigma^2`` (a row at 0 or 1 is
      censored beyond :data:`LOGIT_CAP`); maximum likelihood, and the interval where twice the log
      likelihood ratio is below the chi-square(1) 95% point;
    * with only ``L``: the share of days with ``l != c`` is ``Phi(-1 / (2 sigma))``; its
      Clopper-Pearson interval, mapped through that increasing function.
    """
    name = "context_noise"
    later = np.arange(panel.days)[None, :] > 0
    if panel.sensed is not None:
        m = later & panel.logged & ~np.isnan(panel.sensed)
        if m.sum() >= MIN_SENSED:
            return _noise_from_probability(panel.sensed[m], panel.context[m])
    if panel.inferred is not None:
        m = later & panel.logged & (panel.inferred >= 0)
        if m.sum() >= MIN_SENSED:
            return _noise_from_inferred(panel.inferred[m], panel.context[m])
    return Estimate(name, 0.0, 0.0, BY_NAME[name].high, False,
                    note=f"the log has no sensed context (a P or L column on at least {MIN_SENSED} days after the "
                         "first)")


def _noise_from_probability(p1: np.ndarray, c: np.ndarray) -> Estimate:
    name = "context_noise"
    if np.all(p1 == c):
        return Estimate(name, PERFECT_INFERENCE_SIGMA, 0.0, PERFECT_INFERENCE_SIGMA, True,
                        note="the sensed context equals the true one: inference is perfect (a noise sd of at most 0.1)")
    with np.errstate(divide="ignore"):
        logit = np.log(p1) - np.log1p(-p1)
    high, low = logit >= LOGIT_CAP, logit <= -LOGIT_CAP
    exact = ~(high | low)
    centre = c - 0.5

    def loglik(sigma: float) -> float:
        tau = 1.0 / sigma**2
        sd = np.sqrt(tau)
        mu = centre * tau
        out = stats.norm.logpdf(logit[exact], mu[exact], sd).sum()
        out += stats.norm.logsf(LOGIT_CAP, mu[high], sd).sum() + stats.norm.logcdf(-LOGIT_CAP, mu[low], sd).sum()
        return float(out)

    lo_b, hi_b = PERFECT_INFERENCE_SIGMA, BY_NAME[name].high
    res = optimize.minimize_scalar(lambda z: -loglik(float(np.exp(z))), bounds=(np.log(lo_b), np.log(hi_b)),
                                   method="bounded", options={"xatol": 1e-8})
    best = float(np.exp(res.x))
    top = loglik(best)
    cut = top - 0.5 * float(stats.chi2.ppf(0.95, 1))

    def edge(a: float, b: float) -> float:
        if (loglik(a) - cut) * (loglik(b) - cut) > 0:
            return a
        return float(optimize.brentq(lambda z: loglik(z) - cut, a, b, xtol=1e-10))

    lo = edge(lo_b, best) if best > lo_b else lo_b
    hi = edge(hi_b, best) if best < hi_b else hi_b
    return Estimate(name, best, min(lo, best), max(hi, best), not _wide(name, lo, hi, best))


def _noise_from_inferred(inferred: np.ndarray, c: np.ndarray) -> Estimate:
    name = "context_noise"
    n, k = inferred.size, int((inferred != c).sum())
    r_lo = float(stats.beta.ppf(0.025, k, n - k + 1)) if k > 0 else 0.0
    r_hi = float(stats.beta.ppf(0.975, k + 1, n - k)) if k < n else 1.0

    def sigma(rate: float) -> float:  # the inverse of Phi(-1 / (2 sigma)), capped at the range
        if rate <= 0.0:
            return 0.0
        if rate >= 0.5:
            return BY_NAME[name].high
        return float(min(BY_NAME[name].high, -0.5 / stats.norm.ppf(rate)))

    if k == 0:
        hi = max(sigma(r_hi), PERFECT_INFERENCE_SIGMA)
        return Estimate(name, min(PERFECT_INFERENCE_SIGMA, hi), 0.0, hi, not _wide(name, 0.0, hi, 0.0),
                        note="the inferred context was never wrong")
    est, lo, hi = sigma(k / n), sigma(r_lo), sigma(r_hi)
    return Estimate(name, est, lo, hi, not _wide(name, lo, hi, est),
                    note=f"from the share of days the inferred context was wrong ({k} of {n})")


# ----------------------------------------------------------------------------- leaving
class _Leaving:
    """The leaving part: each participant's days in the study and the day it left (if it did)."""

    def __init__(self, panel: PanelLog, dynamics: DynamicsConfig, fixed: dict[str, float]):
        t = np.arange(panel.days)[None, :]
        end = np.where(panel.left >= 0, panel.left, panel.last)
        self.stay = (t <= end[:, None]) & (t != panel.left[:, None])  # in the study and not leaving that day
        self.leave = t == panel.left[:, None]
        self.action, self.context = panel.action, np.where(panel.context >= 0, panel.context, 0)
        self.dynamics = dynamics
        self.fixed = fixed
        self.free = [n for n in DROPOUT if n not in fixed]
        self.exact_set: dict[str, tuple[float, float, float]] | None = None
        self.profile_set: dict[str, tuple[float, float, float]] | None = None
        self.note = ""

    def loglik(self, decay: np.ndarray, increment: np.ndarray, threshold: np.ndarray) -> np.ndarray:
        """Log-likelihood ``(G, K)`` for ``G`` (decay, increment) pairs and ``K`` thresholds."""
        out = np.empty((decay.size, threshold.size))
        n_cells = self.stay.size
        step = max(1, MAX_CELLS // max(1, n_cells * threshold.size))
        for start in range(0, decay.size, step):
            d = disengagement_after(self.action, self.context, decay[start:start + step],
                                    increment[start:start + step])
            q = leave_hazard(d[:, None], threshold[None, :, None, None])  # (g, K, N, T)
            out[start:start + step] = (np.log1p(-q) * self.stay).sum(axis=(2, 3)) + (np.log(q) * self.leave).sum(
                axis=(2, 3))
        return out

    def _values(self, grids: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a = grids.get("disengagement_decay", np.array([self.fixed.get("disengagement_decay", 0.0)]))
        b = grids.get("disengagement_increment", np.array([self.fixed.get("disengagement_increment", 0.0)]))
        c = grids.get("disengagement_threshold", np.array([self.fixed.get("disengagement_threshold", 1.0)]))
        return a, b, c

    def _grid(self, lows: dict[str, float], highs: dict[str, float], k: int):
        grids = {n: np.linspace(lows[n], highs[n], k) for n in self.free}
        a, b, c = self._values(grids)
        A, B = np.meshgrid(a, b, indexing="ij")
        ll = self.loglik(A.ravel(), B.ravel(), c).reshape(a.size, b.size, c.size)
        return grids, (a, b, c), ll

    @property
    def filtered(self) -> bool:
        """The stochastic variant: ``d`` is latent noise too, so the likelihood needs the forward filter."""
        dyn = self.dynamics
        return dyn.variant == "stochastic" and (dyn.stochastic_kind == "beta" or dyn.stochastic_width > 0)

    def posterior(self, rng: np.random.Generator) -> np.ndarray:
        """``(M, len(free))`` draws from the flat-prior posterior of the free leaving parameters."""
        if not self.free:
            return np.zeros((0, 0))
        if self.filtered:
            return self._filtered_posterior(rng)
        exact = self._feasible_set(rng)
        if exact is not None:
            return exact
        self.note = ("no parameter values explain every leaving day exactly: the leaving rule is fitted allowing "
                     "slips (each day it gets wrong costs a factor 1e-4)")
        return self._grid_posterior(rng)

    def summary(self, samples: np.ndarray) -> dict[str, tuple[float, float, float]]:
        """``{name: (estimate, lo95, hi95)}``: for the stochastic variant, the maximum of the likelihood and
        the profile-likelihood interval; for a deterministic log the rule explains exactly, a point of
        the set of explaining values and the set's extent (its bounds are certain, not a 95% interval);
        otherwise the posterior's median and 2.5 / 97.5% quantiles."""
        if self.exact_set is not None:
            return self.exact_set
        if self.profile_set is not None:
            return self.profile_set
        out = {}
        for j, name in enumerate(self.free):
            lo, med, hi = (float(v) for v in np.quantile(samples[:, j], [0.025, 0.5, 0.975]))
            out[name] = (med, lo, hi)
        return out

    def _threshold_bounds(self, decay: np.ndarray, increment: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(A (G,), B (G,))``: the rule ``d' >= threshold`` explains every day iff ``A < threshold <= B``.

        ``A`` is the largest ``d'`` of a day a participant stayed, ``B`` the smallest ``d'`` of a day one left
        (infinite if nobody left)."""
        lo, hi = np.empty(decay.size), np.empty(decay.size)
        step = max(1, MAX_CELLS // max(1, self.stay.size))
        for start in range(0, decay.size, step):
            d = np.clip(disengagement_after(self.action, self.context, decay[start:start + step],
                                            increment[start:start + step]), 1e-9, 1.0)
            lo[start:start + step] = np.where(self.stay[None], d, -np.inf).max(axis=(1, 2))
            hi[start:start + step] = np.where(self.leave[None], d, np.inf).min(axis=(1, 2))
        return lo, hi

    def _feasible_set(self, rng: np.random.Generator, coarse: int = 41, fine: int = 41) -> np.ndarray | None:
        """Draws from the flat posterior on the set of values that explain every leaving day exactly.

        A deterministic world's leaving days are explained exactly by a set of parameter values, not by
        one: the threshold's feasible interval is computed exactly for each (decay, increment) of a
        grid (:meth:`_threshold_bounds`), coarse over the valid ranges, then fine over the box around
        the coarse feasible points (a finer coarse grid if it finds none). ``None`` if no grid point
        explains every day (the log is not from this rule, or the set is thinner than the finest grid).
        """
        names2 = [n for n in DROPOUT[:2] if n in self.free]
        thr_free = "disengagement_threshold" in self.free
        thr_low, thr_high = BY_NAME["disengagement_threshold"].low, BY_NAME["disengagement_threshold"].high
        fixed_thr = self.fixed.get("disengagement_threshold", 1.0)

        def evaluate(box: dict[str, tuple[float, float]], k: int):
            axes = {n: np.linspace(*box[n], k) for n in names2}
            a, b, _ = self._values(axes)
            A, B = (m.ravel() for m in np.meshgrid(a, b, indexing="ij"))
            lo, hi = self._threshold_bounds(A, B)
            hi = np.minimum(hi, thr_high)
            lo = np.maximum(lo, thr_low - 1e-12)
            ok = lo < hi if thr_free else (lo < fixed_thr) & (fixed_thr <= hi)
            steps = {n: (axes[n][1] - axes[n][0]) if k > 1 else 0.0 for n in names2}
            return A, B, lo, hi, ok, steps

        full = {n: (BY_NAME[n].low, BY_NAME[n].high) for n in names2}
        for k in (coarse, 3 * coarse):
            A, B, lo, hi, ok, steps = evaluate(full, k if names2 else 1)
            if ok.any() or not names2:
                break
        if not ok.any():
            return None
        if names2:  # refine in the box around the feasible points
            cols = {"disengagement_decay": A, "disengagement_increment": B}
            box = {n: (max(BY_NAME[n].low, float(cols[n][ok].min()) - steps[n]),
                       min(BY_NAME[n].high, float(cols[n][ok].max()) + steps[n])) for n in names2}
            refined = evaluate(box, fine)
            if refined[4].any():
                A, B, lo, hi, ok, steps = refined
        idx = np.flatnonzero(ok)
        weight = (hi[idx] - lo[idx]) if thr_free else np.ones(idx.size)
        weight = np.maximum(weight, 1e-12)
        pick = idx[rng.choice(idx.size, size=POSTERIOR_SAMPLES, p=weight / weight.sum())]
        columns = {"disengagement_decay": A[pick], "disengagement_increment": B[pick]}
        if thr_free:
            columns["disengagement_threshold"] = lo[pick] + (hi[pick] - lo[pick]) * (1.0 - rng.random(pick.size))
        samples = np.column_stack([columns[n] for n in self.free])
        # the estimate: the explaining point nearest the draws' median; the interval: the set's extent
        spans = np.array([BY_NAME[n].high - BY_NAME[n].low for n in self.free])
        median = np.median(samples, axis=0)
        point = samples[int(np.argmin((((samples - median) / spans) ** 2).sum(axis=1)))]
        bounds = {}
        for j, name in enumerate(self.free):
            if name == "disengagement_threshold":
                low, high = float(lo[idx].min()), float(hi[idx].max())
            else:  # the feasible grid points' extent, widened by the grid's resolution
                half = steps[name]
                values = (A if name == "disengagement_decay" else B)[idx]
                low = max(BY_NAME[name].low, float(values.min()) - half)
                high = min(BY_NAME[name].high, float(values.max()) + half)
            bounds[name] = (float(point[j]), low, high)
        self.exact_set = bounds
        return samples

    def _filtered_posterior(self, rng: np.random.Generator) -> np.ndarray:
        """Draws from the forward filter's posterior: a global search for its modes, then adaptive importance
        sampling from a mixture with one component per mode.

        The likelihood is a set of narrow ridges (one per number of wrong messages it takes to leave), and
        a small log can have several modes. So the search evaluates a coarse grid over the valid ranges
        (with :data:`SEARCH_BINS` bins of ``d``, all points at once), and runs Nelder-Mead (with the full
        filter) from its best local maxima. Each mode within :data:`MODE_GAP` of the best gets a Student-t
        component (4 degrees of freedom) with twice the spread of the normal approximation there (the
        curvature, floored where the data leave a direction free). Each later round refits every component
        to the weighted draws it is responsible for (population Monte Carlo, Cappé et al. 2008: the
        mixture's weights, means and covariances, the covariances wider by half); every draw is weighted
        against the mixture of all rounds' proposals. All are kept inside the valid ranges.
        """
        names = self.free
        dim = len(names)
        lows = np.array([BY_NAME[n].low for n in names])
        highs = np.array([BY_NAME[n].high for n in names])
        message = self.action > 0
        correct = is_correct(self.action, self.context)
        day_class = np.where(message, np.where(correct, 1, 2), 0)

        everyone = slice(None)

        def loglik(x: np.ndarray, bins: int = HMM_BINS, who=everyone) -> np.ndarray:
            x = np.clip(np.atleast_2d(x), lows, highs)
            cols = dict(zip(names, x.T))
            a, b, c = (cols.get(n, np.full(len(x), self.fixed.get(n, 0.0))) for n in DROPOUT)
            return leave_loglik_filtered(day_class[who], self.stay[who], self.leave[who], a, b, c, self.dynamics, bins)

        def one(x: np.ndarray, bins: int = HMM_BINS, who=everyone) -> float:
            return float(loglik(x, bins, who)[0])

        # the global search: a coarse grid's local maxima, then Nelder-Mead from the best of them; on a large
        # log, on participants drawn until they hold SEARCH_ROWS days (the search only has to find the basins)
        days_in = (self.stay | self.leave).sum(axis=1)
        who: slice | np.ndarray = everyone
        if days_in.sum() > SEARCH_ROWS:
            drawn = rng.permutation(days_in.size)
            who = np.sort(drawn[:int(np.searchsorted(np.cumsum(days_in[drawn]), SEARCH_ROWS)) + 1])
        axes = [np.linspace(lo, hi, SEARCH_GRID) for lo, hi in zip(lows, highs)]
        mesh = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, dim)
        coarse = loglik(mesh, SEARCH_BINS, who).reshape((SEARCH_GRID,) * dim)
        peak = coarse == ndimage.maximum_filter(coarse, size=3, mode="nearest")
        order = np.argsort(-coarse[peak])
        starts = mesh[np.flatnonzero(peak.ravel())[order]][:SEARCH_STARTS]
        found = []
        for x0 in starts:
            res = optimize.minimize(lambda x: -one(x, SEARCH_BINS, who), x0, method="Nelder-Mead",
                                    bounds=list(zip(lows, highs)), options={"xatol": 1e-3, "fatol": 1e-2, "maxiter": 300})
            found.append((np.clip(res.x, lows, highs), -float(res.fun)))
        if who is not everyone:  # the modes compared on the whole log
            whole = loglik(np.array([x for x, _ in found]))
            found = [(x, float(v)) for (x, _), v in zip(found, whole)]
        found.sort(key=lambda r: -r[1])
        modes: list[np.ndarray] = []
        for x, value in found:
            if value >= found[0][1] - MODE_GAP and all(np.abs((x - m) / (highs - lows)).max() > 0.02 for m in modes):
                modes.append(x)
        # one component per mode: the normal approximation there, twice as wide, as a t
        step = 1e-3 * (highs - lows)
        floor = 1.0 / (0.25 * (highs - lows).max()) ** 2  # a free direction: spread a quarter of the range
        means, covs = [], []
        for x0 in modes:
            centre = np.clip(x0, lows + 2 * step, highs - 2 * step)
            hess = -_hessian(one, centre, step)
            vals, vecs = np.linalg.eigh(0.5 * (hess + hess.T))
            means.append(x0)
            covs.append((vecs / np.maximum(vals, floor)) @ vecs.T * 4.0)
        anchors = list(zip(means, covs))  # the modes' own components stay in every round's proposal
        mix = np.full(len(modes), 1.0 / len(modes))
        # adaptive importance sampling from the mixture, all draws weighted against every round's mixture
        rounds: list[list[tuple[np.ndarray, np.ndarray, float]]] = []
        xs = np.zeros((0, dim))
        ll = np.zeros(0)
        per_round = PROPOSALS // ROUNDS
        ess = 0.0
        for round_ in range(ROUNDS):
            if who is not everyone and round_ >= 2 and ess >= LARGE_ESS:
                break  # a large log's posterior is near-normal about its maximum: enough draws already
            comps = [(m, c, (1.0 - ANCHORED) * pi) for m, c, pi in zip(means, covs, mix)]
            comps += [(m, c, ANCHORED / len(anchors)) for m, c in anchors]
            counts = rng.multinomial(per_round, [pi for _, _, pi in comps])
            parts, new = [], []
            for (m, c, pi), k in zip(comps, counts):
                chol = np.linalg.cholesky(c + 1e-12 * np.eye(dim))
                x, share = _t_in_box(m, chol, max(int(k), 1), lows, highs, rng)
                parts.append((m, chol, np.log(pi) - np.log(max(share, 1e-12))))
                new.append(x)
            rounds.append(parts)
            new_x = np.concatenate(new)
            xs = np.concatenate([xs, new_x])
            ll = np.concatenate([ll, loglik(new_x)])
            logq = np.logaddexp.reduce([_t_logpdf(xs, m, c) + z for comps_r in rounds for m, c, z in comps_r],
                                       axis=0) - np.log(len(rounds))
            logw = ll - logq
            w = np.exp(logw - logw.max())
            w /= w.sum()
            ess = float(1.0 / np.sum(w**2))
            # responsibilities of the last round's adapted components, then each refitted to its share
            last = np.array([_t_logpdf(xs, m, c) + z for m, c, z in parts[:len(means)]])  # (J, M)
            resp = np.exp(last - np.logaddexp.reduce(last, axis=0))
            share = resp @ w
            keep = share > 1e-3
            means, covs = [], []
            for j in np.flatnonzero(keep):
                wj = w * resp[j] / share[j]
                mj = wj @ xs
                dev = xs - mj
                means.append(mj)
                covs.append(1.5 * (dev * wj[:, None]).T @ dev + np.diag((1e-3 * (highs - lows)) ** 2))
            mix = share[keep] / share[keep].sum()
        # the estimate: the likelihood's maximum (the best point seen, polished); the interval: the profile
        # likelihood's, the extent of the region within PROFILE_DROP of the maximum
        cloud = np.concatenate([xs, np.array(modes)])
        values = np.concatenate([ll, loglik(np.array(modes))])
        res = optimize.minimize(lambda x: -one(x), cloud[values.argmax()], method="Nelder-Mead",
                                bounds=list(zip(lows, highs)), options={"xatol": 1e-4, "fatol": 1e-3, "maxiter": 200})
        cloud = np.concatenate([cloud, np.clip(res.x, lows, highs)[None]])
        values = np.concatenate([values, [-res.fun]])
        dev = xs - w @ xs
        cov = (dev * w[:, None]).T @ dev + np.diag((1e-3 * (highs - lows)) ** 2)
        best, lo, hi = _profile_extent(loglik, cloud, values, cov, lows, highs, rng,
                                       PUSH_DRAWS if who is everyone else LARGE_PUSH_DRAWS)
        self.profile_set = {n: (float(best[j]), float(lo[j]), float(hi[j])) for j, n in enumerate(names)}
        pick = rng.choice(len(xs), size=POSTERIOR_SAMPLES, p=w)
        return xs[pick]

    def _grid_posterior(self, rng: np.random.Generator) -> np.ndarray:
        lows = {n: BY_NAME[n].low for n in self.free}
        highs = {n: BY_NAME[n].high for n in self.free}
        grids, values, ll = self._grid(lows, highs, 13)
        keep = ll >= ll.max() - 15.0
        names = DROPOUT
        for axis, name in enumerate(names):
            if name not in self.free:
                continue
            idx = np.flatnonzero(keep.any(axis=tuple(i for i in range(3) if i != axis)))
            g = grids[name]
            width = g[1] - g[0]
            lows[name] = max(BY_NAME[name].low, g[idx.min()] - width)
            highs[name] = min(BY_NAME[name].high, g[idx.max()] + width)
        grids, values, ll = self._grid(lows, highs, 17)
        w = np.exp(ll - ll.max()).ravel()
        w /= w.sum()
        cells = rng.choice(w.size, size=POSTERIOR_SAMPLES, p=w)
        coords = np.unravel_index(cells, ll.shape)
        out = []
        for axis, name in enumerate(names):
            if name not in self.free:
                continue
            g = grids[name]
            width = (g[1] - g[0]) if g.size > 1 else 0.0
            v = g[coords[axis]] + rng.uniform(-0.5, 0.5, POSTERIOR_SAMPLES) * width
            out.append(np.clip(v, BY_NAME[name].low, BY_NAME[name].high))
        return np.column_stack(out)


# ----------------------------------------------------------------------------- the whole fit
def fit_log(panel: PanelLog, dynamics: DynamicsConfig, fixed: dict[str, float] | None = None,
            seed: int = 0) -> Fit:
    """Fit ``panel`` with the model family of ``dynamics`` (its variant and noise kind); ``fixed`` pins parameters.

    Deterministic given ``seed`` (the replays of the noise estimate and the posterior draws use it).
    """
    check_enough(panel)
    fixed = dict(fixed or {})
    unknown = sorted(set(fixed) - set(BY_NAME))
    if unknown:
        raise ValueError(f"unknown parameter(s) {unknown} to fix; allowed: {', '.join(BY_NAME)}")
    rng = np.random.default_rng(seed)
    notes: list[str] = []
    estimates: dict[str, Estimate] = {}

    # step counts
    sc = _StepCounts(panel, fixed, dynamics, seed)
    x, beta = sc.solve()
    working = None
    if latent_noise(dynamics):  # a second pass, generalised least squares in the covariance the first implies
        J = sc.jacobian(x, beta)
        first = _NoiseEquation(sc, x, beta, J, np.linalg.pinv(J.T @ J, rcond=1e-12), seed)
        s2 = float(fixed["step_noise_sd"]) ** 2 if "step_noise_sd" in fixed else first.root()
        working = _Working(first.blocks, first.S, first.tau2, s2)
        x, beta = sc.reweigh(working, x)
    mean = sc.mean(x, beta)
    resid = sc.y - mean
    names = tuple(sc.free_h) + tuple(LINEAR[i] for i in sc.free_lin)
    theta = np.concatenate([x, beta])
    J = sc.jacobian(x, beta)
    informed = _identified_in_data(J)
    n_part = panel.n
    A = J.T @ J if working is None else working.gram(J)
    A_inv = np.linalg.pinv(A, rcond=1e-12)
    cov = _cluster_cov(J, resid, sc.rows, n_part, A_inv, working)
    tq = float(stats.t.ppf(0.975, max(1, n_part - 1)))
    dof = max(1, resid.size - len(names))
    residual_sd = float(np.sqrt(np.sum(resid**2) / dof))
    for j, name in enumerate(names):
        p = BY_NAME[name]
        se = float(np.sqrt(max(cov[j, j], 0.0)))
        raw = float(theta[j])
        half = max(tq * se, ROUND_OFF * (1.0 + abs(raw)))  # an exact fit is exact to the optimiser's tolerance
        lo, hi = (min(max(v, p.low), p.high) for v in (raw - half, raw + half))
        # an interval wholly beyond a bound would be cut to a point: the values within its width of the bound
        if raw + half < p.low:
            hi = min(p.high, p.low + 2.0 * half)
        elif raw - half > p.high:
            lo = max(p.low, p.high - 2.0 * half)
        est = min(max(raw, p.low), p.high)  # the interval is the unconstrained one, cut to the range (never inverted)
        if not informed[j]:
            estimates[name] = Estimate(name, est, p.low, p.high, False,
                                       note="the log carries no information on it" + _why_not(name, panel))
        else:
            estimates[name] = Estimate(name, est, lo, hi, not _wide(name, lo, hi, est))
    _trade_offs(estimates, names, cov)
    for name in HABITUATION + LINEAR:
        if name in fixed:
            estimates[name] = Estimate(name, float(fixed[name]), float(fixed[name]), float(fixed[name]), True, True)

    # noise
    fitted_values = {n: e.estimate for n, e in estimates.items() if e.identified and not e.fixed} | {
        n: v for n, v in fixed.items() if n in HABITUATION + LINEAR}
    world = with_values(dynamics, fitted_values)
    scale = 1.0 + float(np.mean(np.abs(sc.y)))
    noise = (0.0, 0.0)
    if dynamics.variant == "stochastic":
        if "step_noise_sd" in fixed:
            s = float(fixed["step_noise_sd"])
            estimates["step_noise_sd"] = Estimate("step_noise_sd", s, s, s, True, True)
            noise = (s, 0.0)
        else:
            s, se, lo, hi = _noise_sd(sc, x, beta, J, A_inv, n_part, seed, working)
            noise = (s, se)
            estimates["step_noise_sd"] = Estimate("step_noise_sd", s, lo, hi, not _wide("step_noise_sd", lo, hi, s))
        world = with_values(world, {"step_noise_sd": noise[0]})
    elif residual_sd > 1e-6 * scale:
        notes.append(f"the deterministic model leaves step counts unexplained (residual sd {residual_sd:.3g}): the "
                     "fitted world is the stochastic variant with step noise of that sd and no noise on h and d")
        world = DynamicsConfig.model_validate({**world.model_dump(), "variant": "stochastic", "stochastic_width": 0.0,
                                               "stochastic_kind": "uniform", "step_noise_sd": residual_sd})
        noise = (residual_sd, residual_sd / np.sqrt(2.0 * dof))
        estimates["step_noise_sd"] = Estimate("step_noise_sd", residual_sd, max(0.0, residual_sd - 1.96 * noise[1]),
                                              residual_sd + 1.96 * noise[1], True,
                                              note="residual sd: the log is noisier than the deterministic model")
    else:
        estimates["step_noise_sd"] = Estimate("step_noise_sd", 0.0, 0.0, 0.0, True, True,
                                              note="deterministic world: the log is fitted exactly")

    # leaving
    lv = _Leaving(panel, world, fixed)
    samples = lv.posterior(rng)
    if lv.note:
        notes.append(lv.note)
    if samples.size:
        for name, (med, lo, hi) in lv.summary(samples).items():
            identified = not _wide(name, lo, hi, med)
            estimates[name] = Estimate(name, med, lo, hi, identified,
                                       note="" if identified else "the log's leaving days do not pin it down"
                                       + _why_not(name, panel))
        if samples.shape[1] > 1:
            _trade_offs(estimates, tuple(lv.free), np.cov(samples.T))
    for name in DROPOUT:
        if name in fixed:
            estimates[name] = Estimate(name, float(fixed[name]), float(fixed[name]), float(fixed[name]), True, True)
    if "context_noise" in fixed:
        s_c = float(fixed["context_noise"])
        estimates["context_noise"] = Estimate("context_noise", s_c, s_c, s_c, True, True)
    else:
        estimates["context_noise"] = context_noise(panel)
    if estimates["context_noise"].identified:
        world = with_values(world, {"context_noise": estimates["context_noise"].estimate})
    # the leaving values explain the leaving days together (the exact set's point, or the likelihood's maximum): the
    # world takes them all, or an unidentified one at the config's value would undo the others (a threshold of
    # 0.99 beside a fitted increment of 0.04: nobody would leave)
    jointly = set(lv.exact_set or lv.profile_set or ())
    world = with_values(world, {n: estimates[n].estimate for n in DROPOUT if estimates[n].identified or n in jointly})
    for name, e in estimates.items():
        if not e.identified and not e.fixed and name in jointly:
            how = "one of the values that explain them" if lv.exact_set else "the likeliest value"
            notes.append(f"{BY_NAME[name].label} ({name}) is not identified by this log (it explains the leaving days "
                         f"{'' if lv.exact_set else 'about as well '}anywhere in [{e.lo95:.3g}, {e.hi95:.3g}]): the "
                         f"fitted world takes {e.estimate:.3g}, {how} together with the other leaving parameters; "
                         "the draws span them all")
        elif not e.identified and not e.fixed:
            notes.append(f"{BY_NAME[name].label} ({name}) is not identified by this log: the fitted world keeps the "
                         f"config's value {BY_NAME[name].value(dynamics):g}")
    full_mean = np.full(panel.reward.shape, np.nan)
    full_mean[sc.mask] = mean
    ordered = {p.name: estimates[p.name] for p in PARAMETERS if p.name in estimates}
    return Fit(ordered, world, dynamics, panel, names, theta, cov, noise, tuple(lv.free), samples, full_mean,
               residual_sd, notes, seed)


T_DOF = 4  # degrees of freedom of the importance sampler's t proposals


def _profile_extent(loglik, cloud: np.ndarray, values: np.ndarray, cov: np.ndarray, lows: np.ndarray,
                    highs: np.ndarray, rng: np.random.Generator,
                    draws: int = PUSH_DRAWS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(best, lo, hi)`` ``(d,)``: the maximum and each coordinate's profile-likelihood 95% interval.

    The profile interval of a coordinate is the extent, along it, of the region where the
    log-likelihood is within :data:`PROFILE_DROP` (half the 95% point of chi-square with 1 degree of
    freedom) of its maximum. It is read from the points evaluated so far (``cloud (M, d)``, their
    log-likelihoods ``values (M,)``), then each end is pushed outward: from the region's most extreme
    point, :data:`PUSH_ROUNDS` rounds of ``draws`` steps outward that follow the ridge (the
    other coordinates moved by their regression on this one under the posterior covariance ``cov``,
    plus a jitter of their conditional spread), all ends evaluated at once by ``loglik ((n, d) ->
    (n,))``; the step grows after a round that got further and shrinks after one that did not.
    """
    d = cloud.shape[1]
    top = float(values.max())
    best = cloud[values.argmax()]
    inside = cloud[values >= top - PROFILE_DROP]
    ends = [(j, side, inside[np.argmax(side * inside[:, j])].copy()) for j in range(d) for side in (-1.0, 1.0)]
    sd = np.sqrt(np.diag(cov))
    steps = [0.5 * sd[j] for j, _, _ in ends]
    done = [False] * len(ends)
    for _ in range(PUSH_ROUNDS):
        batch = []
        for k, (j, side, x) in enumerate(ends):
            others = [i for i in range(d) if i != j]
            t = np.clip(x[j] + side * steps[k] * rng.random(draws), lows[j], highs[j])
            c = np.empty((draws, d))
            c[:, j] = t
            if others:
                slope = cov[others, j] / cov[j, j]
                cond = cov[np.ix_(others, others)] - np.outer(slope, cov[j, others])
                jitter = np.sqrt(np.maximum(np.diag(cond), 0.0)) * rng.choice([0.1, 0.3, 1.0], (draws, 1))
                c[:, others] = x[others] + np.outer(t - x[j], slope) + jitter * rng.standard_normal((draws,
                                                                                                    len(others)))
            batch.append(np.clip(c, lows, highs))
        ll = loglik(np.concatenate(batch)).reshape(len(ends), draws)
        if ll.max() > top:  # a better maximum on the way
            k, i = np.unravel_index(ll.argmax(), ll.shape)
            top, best = float(ll.max()), batch[k][i].copy()
        for k, (j, side, x) in enumerate(ends):
            ok = ll[k] >= top - PROFILE_DROP
            further = ok & (side * (batch[k][:, j] - x[j]) > 0)
            if further.any():
                i = np.flatnonzero(further)[np.argmax(side * batch[k][further, j])]
                ends[k] = (j, side, batch[k][i].copy())
                steps[k] *= 1.5
            else:
                steps[k] *= 0.5
            done[k] = ends[k][2][j] <= lows[j] if side < 0 else ends[k][2][j] >= highs[j]
        if all(done):
            break
    lo = np.array([min(ends[2 * j][2][j], best[j]) for j in range(d)])
    hi = np.array([max(ends[2 * j + 1][2][j], best[j]) for j in range(d)])
    return best, lo, hi


def _t_in_box(mean: np.ndarray, chol: np.ndarray, k: int, lows: np.ndarray, highs: np.ndarray,
              rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """``k`` draws ``(k, d)`` of a multivariate t (mean, Cholesky factor) kept inside the box, and the share inside."""
    out: list[np.ndarray] = []
    tried = kept = 0
    while kept < k and tried < 200 * k:
        z = rng.standard_normal((k, mean.size)) / np.sqrt(rng.chisquare(T_DOF, k) / T_DOF)[:, None]
        x = mean + z @ chol.T
        x = x[np.all((x >= lows) & (x <= highs), axis=1)]
        tried += k
        kept += len(x)
        out.append(x)
    x = np.concatenate(out)[:k] if out else np.zeros((0, mean.size))
    if len(x) < k:  # a proposal almost wholly outside: its mean, repeated
        x = np.concatenate([x, np.repeat(np.clip(mean, lows, highs)[None], k - len(x), axis=0)])
    return x, kept / max(tried, 1)


def _t_logpdf(x: np.ndarray, mean: np.ndarray, chol: np.ndarray) -> np.ndarray:
    """Log-density ``(n,)`` of the multivariate t with ``T_DOF`` degrees of freedom at ``x (n, d)``."""
    d = mean.size
    u = np.linalg.solve(chol, (x - mean).T).T
    return (gammaln((T_DOF + d) / 2) - gammaln(T_DOF / 2) - d / 2 * np.log(T_DOF * np.pi)
            - np.log(np.abs(np.diag(chol))).sum() - (T_DOF + d) / 2 * np.log1p((u**2).sum(axis=1) / T_DOF))


def _participant_blocks(rows: np.ndarray, n_part: int) -> list[np.ndarray]:
    """The observed days of each participant that has any, as index arrays into the observed days."""
    order = np.argsort(rows, kind="stable")
    bounds = np.searchsorted(rows[order], np.arange(n_part + 1))
    return [b for b in (order[bounds[i]:bounds[i + 1]] for i in range(n_part)) if b.size]


def _cluster_cov(J: np.ndarray, resid: np.ndarray, rows: np.ndarray, n_part: int, A_inv: np.ndarray,
                 working: _Working | None = None) -> np.ndarray:
    """The cluster-robust (participant) sandwich covariance with the jackknife's leverage correction (CR3).

    Each participant's residuals are inflated by ``(I - H_ii)^-1``, ``H_ii = J_i A^-1 J_i' Q_i`` its
    block of the hat matrix (``Q_i`` the inverse of its working covariance, ``I`` for ordinary least
    squares; ``A = J'QJ``), before they enter the sandwich: the plain sandwich (CR0) is too narrow
    with a few dozen participants, most where one participant's days weigh much in a parameter.
    """
    blocks = _participant_blocks(rows, n_part) if working is None else working.blocks
    scores = np.zeros((len(blocks), J.shape[1]))
    for i, idx in enumerate(blocks):
        Ji = J[idx]
        QJ = Ji if working is None else working.q[i] @ Ji
        H = Ji @ A_inv @ QJ.T
        try:
            adjusted = np.linalg.solve(np.eye(idx.size) - H, resid[idx])
        except np.linalg.LinAlgError:  # a participant that alone determines a direction: no correction
            adjusted = resid[idx]
        scores[i] = QJ.T @ adjusted
    return A_inv @ (scores.T @ scores) @ A_inv * ((n_part - 1) / max(1, n_part))


def _hessian(f, z: np.ndarray, h) -> np.ndarray:
    """Central-difference Hessian of ``f`` at ``z`` (steps ``h``: a number or one per coordinate)."""
    p = z.size
    hs = np.broadcast_to(np.asarray(h, dtype=float), (p,))
    out = np.empty((p, p))
    f0 = f(z)
    for i in range(p):
        for j in range(i, p):
            ei, ej = np.eye(p)[i] * hs[i], np.eye(p)[j] * hs[j]
            if i == j:
                out[i, i] = (f(z + ei) - 2 * f0 + f(z - ei)) / hs[i] ** 2
            else:
                out[i, j] = out[j, i] = (f(z + ei + ej) - f(z + ei - ej) - f(z - ei + ej) + f(z - ei - ej)) / (
                    4 * hs[i] * hs[j])
    return out


def _why_not(name: str, panel: PanelLog) -> str:
    a = panel.action[panel.observed]
    if name == "generic_reward" and not (a == 1).any():
        return " (no generic message was sent)"
    if name in ("tailored_reward", "wrong_tailored_reward") and not (a >= 2).any():
        return " (no tailored message was sent)"
    if name in DROPOUT and not (panel.left >= 0).any():
        return " (nobody left the study in the log)"
    return ""


def _trade_offs(estimates: dict[str, Estimate], names: tuple[str, ...], cov: np.ndarray) -> None:
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    for i, a in enumerate(names):
        for j, b in enumerate(names):
            if j <= i or sd[i] == 0 or sd[j] == 0:
                continue
            r = cov[i, j] / (sd[i] * sd[j])
            if abs(r) > TRADE_OFF:
                for x, y in ((a, b), (b, a)):
                    e = estimates[x]
                    e.note = (e.note + "; " if e.note else "") + f"trades off with {y} (correlation {r:+.2f})"


NOISE_PATHS = 256  # latent paths behind the latent noise's covariance in the step-noise estimate (fewer for long logs)
NOISE_GRID = 25  # points of the log grid on which the weights' variance is searched for the equation's root
WEIGHT_FLOOR = 1e-3  # the working covariance's diagonal gets at least this share of the mean day's variance


class _Working:
    """The working covariance of the second pass: per participant, ``V_i = S_i + s2 I`` - the latent noise's
    covariance over its observed days (:class:`_NoiseEquation`) plus the step noise - at the first pass's estimate.

    The latent noise on ``h`` persists from day to day, so a participant's residuals are strongly
    correlated; generalised least squares in ``V`` uses that (in the Beta world at 50 participants
    the habituation decay's median error fell from 22.5% to 11.5%, ``benchmarks/fit_recovery.py``),
    and stays consistent if ``V`` is off, since the intervals are the cluster sandwich's, not ``V``'s.
    """

    def __init__(self, blocks: list[np.ndarray], S: list[np.ndarray], tau2: np.ndarray, s2: float):
        floor = WEIGHT_FLOOR * float(np.mean(tau2 + max(s2, 0.0))) + 1e-12
        self.blocks = blocks
        chol = [np.linalg.cholesky(Sb + (max(s2, 0.0) + floor) * np.eye(b.size)) for b, Sb in zip(blocks, S)]
        self.q = [linalg.cho_solve((L, True), np.eye(L.shape[0])) for L in chol]
        # the whitening L_i^-1 of every participant at once: blocks padded to the longest, the pad mapped to a
        # spare last column that is dropped again
        n = int(sum(b.size for b in blocks))
        width = max(b.size for b in blocks)
        self.index = np.full((len(blocks), width), n)
        self.inv_chol = np.zeros((len(blocks), width, width))
        for i, (b, L) in enumerate(zip(blocks, chol)):
            self.index[i, :b.size] = b
            self.inv_chol[i, :b.size, :b.size] = linalg.solve_triangular(L, np.eye(b.size), lower=True)
        self.n = n

    def whiten(self, z: np.ndarray) -> np.ndarray:
        """``L_i^-1 z_i`` for each participant: ``z`` ``(G, n)`` or ``(G, n, k)`` over the observed days."""
        padded = np.concatenate([z, np.zeros_like(z[:, :1])], axis=1)[:, self.index]  # (G, B, width[, k])
        white = np.einsum("bij,gbj...->gbi...", self.inv_chol, padded)
        out = np.empty((z.shape[0], self.n + 1) + z.shape[2:])
        out[:, self.index] = white
        return out[:, :self.n]

    def gram(self, J: np.ndarray) -> np.ndarray:
        """``J' V^-1 J``."""
        return sum((q @ J[b]).T @ J[b] for b, q in zip(self.blocks, self.q))


class _NoiseEquation:
    """The step-noise variance from a weighted moment equation, with what the latent noise on ``h`` leaves removed.

    A residual ``r = y - m`` of the fitted step counts is the latent part (``h'`` off its mean, times
    the day's gain) plus the step noise (variance ``s2``, the same every day). With ``S`` the latent
    part's covariance within each participant (from simulated paths of ``h'`` at the estimate) and
    ``M = I - J (J'QJ)^-1 J'Q`` the residual maker of the fit (``Q`` the inverse of its working
    covariance, :class:`_Working`; ``I`` for ordinary least squares),
    ``E[r' U r] = tr(U M S M') + s2 tr(U M M')``: solved for ``s2``. The weights ``U``
    are each day's ``1 / var(r^2)`` - ``2 (tau^2 + s2)^2 + 6 s2^3 / m^2`` for a Gamma noise of mean
    ``m`` - so a quiet day whose Gamma is very skewed (a baseline of 0.1 steps with an sd of 5: most
    days 0, a rare one in the hundreds) weighs little; they depend on ``s2`` itself, so ``s2`` is the
    largest root of ``s2 = estimate(weights at s2)`` (a root near 0 only reflects quiet days at their
    floor). The variance of the estimate comes from each participant's contribution to the equation
    plus the estimate's dependence on the fitted step-count parameters (their influence, participant
    by participant), so the latent noise's within-participant correlation and the fit's own error
    are both in it.
    """

    def __init__(self, sc: _StepCounts, x: np.ndarray, beta: np.ndarray, J: np.ndarray, A_inv: np.ndarray,
                 seed: int, working: _Working | None = None):
        self.sc, self.x, self.beta, self.J, self.A_inv = sc, x, beta, J, A_inv
        self.r = sc.y - sc.mean(x, beta)
        self.blocks = _participant_blocks(sc.rows, int(sc.mask.shape[0]))
        self.q = [np.eye(b.size) for b in self.blocks] if working is None else working.q
        self.qj = [q @ J[b] for b, q in zip(self.blocks, self.q)]  # Q_i J_i
        paths = int(min(NOISE_PATHS, max(32, MAX_CELLS // max(1, self.r.size))))
        n, t = sc.action.shape
        self.uniforms = np.random.default_rng([seed, 7]).random((t, paths, n)) if sc.uniforms is not None else None
        self._h_cov: dict[tuple, list[np.ndarray]] = {}  # the covariance blocks of h' at a habituation value
        self.S, self.tau2 = self.latent(x, beta)
        self.m = np.maximum(np.abs(sc.y - self.r), 1e-3)  # the fitted mean: the Gamma noise's mean
        self.JQQJ = sum(qj.T @ qj for qj in self.qj)

    def latent(self, x: np.ndarray, beta: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
        """The latent part's covariance blocks (one per participant) and its variance per observed day.

        A step count's latent part is ``-(h' - E h') rho`` (``rho`` the day's gain), so its covariance is
        the covariance of ``h'`` across the paths - computed once per habituation value - times ``rho rho'``.
        """
        sc = self.sc
        if self.uniforms is None:
            return [np.zeros((b.size, b.size)) for b in self.blocks], np.zeros(self.r.size)
        key = tuple(np.round(np.clip(x, 0.0, 1.0), 15))
        if key not in self._h_cov:
            decay, inc = (float(v[0]) for v in sc.h_values(np.clip(x, 0.0, 1.0)[None]))
            hs = habituation_paths(sc.action, decay, inc, sc.dynamics, self.uniforms, sc.until)[:, sc.mask]
            dev = hs - hs.mean(axis=0)
            k = max(1, hs.shape[0] - 1)
            if len(self._h_cov) >= 4:
                self._h_cov.clear()
            self._h_cov[key] = [dev[:, b].T @ dev[:, b] / k for b in self.blocks]
        rho = reward_columns(np.zeros(self.r.size), sc.a_obs, sc.c_obs)[:, 2:] @ sc.full_gains(beta)[2:]  # day's gain
        S = [C * np.outer(rho[b], rho[b]) for b, C in zip(self.blocks, self._h_cov[key])]
        tau2 = np.zeros(self.r.size)
        for b, Sb in zip(self.blocks, S):
            tau2[b] = np.diag(Sb)
        return S, tau2

    def weights(self, s2: float) -> np.ndarray:
        u = 1.0 / (2.0 * (self.tau2 + s2) ** 2 + 6.0 * s2**3 / self.m**2)
        return u / u.mean()

    def solve_at(self, u: np.ndarray, r: np.ndarray, S: list[np.ndarray]) -> tuple[float, float, np.ndarray]:
        """``(s2, b, J'QSQJ)``: the equation's solution for weights ``u``, residuals ``r`` and latent blocks
        ``S``, its factor ``b = tr(U M M')``, and the latent part's covariance of the fit's score."""
        J, A_inv = self.J, self.A_inv
        JUJ = J.T @ (J * u[:, None])
        JQUJ = np.zeros_like(JUJ)
        JQSUJ = np.zeros_like(JUJ)
        JQSQJ = np.zeros_like(JUJ)
        tr_us = 0.0
        for b, qj, Sb in zip(self.blocks, self.qj, S):
            UJ = u[b][:, None] * J[b]
            JQUJ += qj.T @ UJ
            SQJ = Sb @ qj
            JQSUJ += SQJ.T @ UJ
            JQSQJ += qj.T @ SQJ
            tr_us += float(np.sum(u[b] * np.diag(Sb)))
        bb = float(u.sum() - 2.0 * np.trace(A_inv @ JQUJ) + np.trace(A_inv @ self.JQQJ @ A_inv @ JUJ))
        a = tr_us - 2.0 * float(np.trace(A_inv @ JQSUJ)) + float(np.trace(A_inv @ JQSQJ @ A_inv @ JUJ))
        return (float(np.sum(u * r**2)) - a) / max(bb, 1e-12), bb, JQSQJ

    def root(self) -> float:
        """The largest root of ``s2 = estimate(weights(s2))`` on a log grid, refined by Brent's method."""
        top = 4.0 * float(np.mean(self.r**2)) + 1e-12
        logs = np.log(top * np.logspace(-6, 0, NOISE_GRID))

        def gap(log_s2: float) -> float:
            s2 = float(np.exp(log_s2))
            return self.solve_at(self.weights(s2), self.r, self.S)[0] - s2

        gaps = np.array([gap(v) for v in logs])
        for k in range(NOISE_GRID - 1, 0, -1):
            if gaps[k - 1] > 0 >= gaps[k]:
                return float(np.exp(optimize.brentq(gap, logs[k - 1], logs[k], xtol=1e-6)))
        # no crossing: the estimate is below the grid's floor (no step noise) or beyond its top
        at = float(np.exp(logs[0] if gaps[0] <= 0 else logs[-1]))
        return max(0.0, self.solve_at(self.weights(at), self.r, self.S)[0])

    def variance(self, s2_u: float) -> tuple[float, float]:
        """``(s2, its variance)`` with the weights at ``s2_u``."""
        J, A_inv, r = self.J, self.A_inv, self.r
        u = self.weights(max(s2_u, 1e-12))
        s2, bb, JQSQJ = self.solve_at(u, r, self.S)
        K = A_inv @ (JQSQJ + s2 * self.JQQJ) @ A_inv
        contrib = np.empty(len(self.blocks))
        psi = np.empty((len(self.blocks), J.shape[1]))
        for i, (b, qj, Sb) in enumerate(zip(self.blocks, self.qj, self.S)):
            Jb = J[b]
            T = Jb @ A_inv @ qj.T  # J_i A^-1 J_i' Q_i
            Vb = Sb + s2 * np.eye(b.size)
            expected = np.diag(Vb) - 2.0 * np.einsum("ij,ji->i", T, Vb) + np.einsum("ij,jk,ik->i", Jb, K, Jb)
            contrib[i] = float(np.sum(u[b] * (r[b] ** 2 - expected))) / bb
            psi[i] = A_inv @ (qj.T @ r[b])
        theta = np.concatenate([self.x, self.beta])
        g = np.zeros(theta.size)
        nx = self.x.size
        at_x = self.sc.columns(self.x[None])[0]  # the design at the estimate's habituation: the gains move alone

        def mean(x: np.ndarray, beta: np.ndarray) -> np.ndarray:
            return self.sc.mean(x, beta) if x is not self.x else at_x @ self.sc.full_gains(beta)

        for j in range(theta.size):  # the estimate's dependence on the step-count parameters (u, J fixed)
            h = 1e-4 if j < nx else 1e-3 * (1.0 + abs(theta[j]))
            up, down = theta.copy(), theta.copy()
            up[j], down[j] = theta[j] + h, theta[j] - h
            if j < nx:
                up[j], down[j] = min(1.0, up[j]), max(0.0, down[j])
            vals = []
            for th in (up, down):
                x, beta = (th[:nx], th[nx:]) if j < nx else (self.x, th[nx:])
                S, _ = self.latent(x, beta)
                vals.append(self.solve_at(u, self.sc.y - mean(x, beta), S)[0])
            g[j] = (vals[0] - vals[1]) / (up[j] - down[j])
        total = contrib + psi @ g
        n = total.size
        return s2, float(n / max(1, n - 1) * np.sum((total - total.mean()) ** 2))


def _noise_sd(sc: _StepCounts, x: np.ndarray, beta: np.ndarray, J: np.ndarray, A_inv: np.ndarray,
              n_part: int, seed: int, working: _Working | None = None) -> tuple[float, float, float, float]:
    """The step-noise sd ``(estimate, se, lo95, hi95)`` (:class:`_NoiseEquation`); ``A_inv`` is ``(J'QJ)^-1``.

    The interval is on the log of the variance, ``s2 exp(+-t se / s2)`` with ``t`` on ``N - 1`` degrees of
    freedom (the variance's sampling distribution is skewed), and its square root that of the sd; an
    estimate of 0 has the interval ``[0, sqrt(t se)]``.
    """
    eq = _NoiseEquation(sc, x, beta, J, A_inv, seed, working)
    s2, var = eq.variance(eq.root())
    se_v = float(np.sqrt(max(var, 0.0)))
    tq = float(stats.t.ppf(0.975, max(1, n_part - 1)))
    if s2 > 0 and se_v > 0:
        lo, hi = s2 * np.exp(-tq * se_v / s2), s2 * np.exp(tq * se_v / s2)
    else:
        lo, hi = 0.0, max(0.0, s2) + tq * se_v
    s = float(np.sqrt(max(s2, 0.0)))
    se = se_v / (2.0 * s) if s > 0 else float(np.sqrt(se_v))
    return s, se, float(np.sqrt(lo)), float(np.sqrt(hi))
