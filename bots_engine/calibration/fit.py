"""Estimate the JITAI parameters from a decision log, with 95% intervals and what the data cannot pin down.

The likelihood conditions on the logged actions: a policy that saw only logged features (any
round - MRT, Sobol or BO) chose them from what the log holds, so their probabilities factor out
and the logged probability is not needed. Two parts, fitted apart because they share no parameter:

* **Step counts** (habituation decay and increment; baseline per context; generic, correctly and
  wrongly tailored gains). Given the habituation parameters, the latent ``h'`` follows from the
  actions (:mod:`.model`) and a step count is linear in the other five, so the fit is nonlinear
  least squares by variable projection: a grid over the two habituation parameters, each point's
  five gains by least squares, then Nelder-Mead from the five best points. Intervals are Wald intervals
  with the cluster-robust (participant) sandwich covariance and ``t`` quantiles on ``N - 1``
  degrees of freedom - robust to the within-participant correlation that the stochastic variant's
  latent noise leaves in the residuals. The noise sd of the stochastic variant is the residual
  variance less what the latent noise alone leaves, found by replaying the log in the fitted
  world without step noise (indirect inference); its interval comes from replays at the estimate.
* **Leaving** (disengagement decay, increment and threshold): each participant's day of leaving
  (or its last day, if it stayed). Deterministic variant: the rule of :func:`.model.leave_hazard`
  (it slips with probability 1e-4) on a grid over the three parameters refined around its mode, so
  the posterior is flat over the parameters that explain every leaving day. Stochastic variant: the
  forward filter of :func:`.model.leave_loglik_filtered`, its maximum, then importance resampling.
  Flat priors on the valid ranges; the posterior's 2.5, 50 and 97.5% quantiles are the interval and
  the estimate.

A parameter is **identified** when its 95% interval is narrower than half its valid range (for the
[0, 1] parameters) or than twice its estimate, at least 10 steps (for step counts), and the data
carry information on it at all (a gain of a message never sent is not identified). A parameter
that is not identified keeps the config's value in the fitted world and is reported as such; a
strong trade-off between two parameters (correlation beyond 0.99) is named.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import optimize, stats

from ..config import DynamicsConfig
from .data import PanelLog, check_enough
from .model import (
    BY_NAME,
    DROPOUT,
    HABITUATION,
    LINEAR,
    PARAMETERS,
    disengagement_after,
    habituation_after,
    leave_hazard,
    leave_loglik_filtered,
    replay,
    reward_columns,
    with_values,
)

STEP_SCALE_FLOOR = 10.0  # steps: an interval of a step-count parameter this narrow is identified, whatever its estimate
TRADE_OFF = 0.99
MAX_CELLS = 4_000_000  # parameter values x observed days evaluated at once (memory)
POSTERIOR_SAMPLES = 4000
GRID = 31  # grid points per habituation parameter before Nelder-Mead
STARTS = 5  # Nelder-Mead starts, from the best grid points
PROPOSALS = 200  # importance-sampling proposals of the stochastic variant's leaving posterior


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
            if self.dropout_names:
                row = self.dropout_samples[rng.integers(len(self.dropout_samples))]
                values.update(dict(zip(self.dropout_names, row)))
            out.append(with_values(self.dynamics, values))
        return out


# ----------------------------------------------------------------------------- the step counts
class _StepCounts:
    """The step-count part of the fit over the observed days of a panel."""

    def __init__(self, panel: PanelLog, fixed: dict[str, float]):
        self.mask = panel.observed
        self.rows = np.nonzero(self.mask)[0]  # participant of each observed day
        self.y = panel.reward[self.mask]
        self.action, self.context = panel.action, panel.context
        self.a_obs, self.c_obs = panel.action[self.mask], panel.context[self.mask]
        self.fixed = fixed
        self.free_h = [n for n in HABITUATION if n not in fixed]
        self.free_lin = [i for i, n in enumerate(LINEAR) if n not in fixed]
        self.fixed_lin = [i for i, n in enumerate(LINEAR) if n in fixed]
        self.fixed_lin_values = np.array([fixed[LINEAR[i]] for i in self.fixed_lin])

    def h_values(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(decay (G,), increment (G,))`` from free values ``x (G, len(free_h))`` and the fixed ones."""
        g = x.shape[0]
        cols = {n: x[:, j] for j, n in enumerate(self.free_h)}
        return tuple(cols.get(n, np.full(g, self.fixed.get(n, 0.0))) for n in HABITUATION)  # type: ignore[return-value]

    def columns(self, x: np.ndarray) -> np.ndarray:
        decay, inc = self.h_values(x)
        h = habituation_after(self.action, decay, inc)[:, self.mask]
        return reward_columns(h, self.a_obs, self.c_obs)  # (G, n, 5)

    def profile(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(rss (G,), gains (G, free linear))`` with the free gains at their least-squares values."""
        rss, gains = [], []
        step = max(1, MAX_CELLS // max(1, self.y.size * 5))
        for start in range(0, x.shape[0], step):
            X = self.columns(x[start:start + step])
            target = np.broadcast_to(self.y - (X[..., self.fixed_lin] @ self.fixed_lin_values if self.fixed_lin
                                               else 0.0), X.shape[:2])
            Xf = X[..., self.free_lin]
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

    def mean(self, x: np.ndarray, beta: np.ndarray) -> np.ndarray:
        """The model's step counts ``(n,)`` at free habituation values ``x (d,)`` and free gains ``beta``."""
        X = self.columns(x[None])[0]
        full = np.zeros(len(LINEAR))
        full[self.free_lin] = beta
        full[self.fixed_lin] = self.fixed_lin_values
        return X @ full

    def solve(self) -> tuple[np.ndarray, np.ndarray]:
        """The least-squares ``(free habituation values, free gains)``."""
        d = len(self.free_h)
        if d == 0:
            x = np.zeros(0)
            return x, self.profile(x[None])[1][0]
        grid_1d = np.linspace(0.0, 1.0, GRID if d == 2 else 4 * GRID)
        grid = np.stack(np.meshgrid(*[grid_1d] * d, indexing="ij"), axis=-1).reshape(-1, d)
        rss, _ = self.profile(grid)

        def objective(v: np.ndarray) -> float:
            return float(self.profile(np.clip(v, 0.0, 1.0)[None])[0][0])

        # the cap h' <= 1 makes the surface kinked, with several basins: Nelder-Mead from the best grid points
        best_x, best_f = grid[int(np.argmin(rss))], float(rss.min())
        for k in np.argsort(rss)[:STARTS]:
            res = optimize.minimize(objective, grid[k], method="Nelder-Mead", bounds=[(0.0, 1.0)] * d,
                                    options={"xatol": 1e-9, "fatol": 1e-12 * (1.0 + float(rss.min())),
                                             "maxiter": 2000})
            if res.fun < best_f:
                best_x, best_f = np.clip(res.x, 0.0, 1.0), float(res.fun)
        return best_x, self.profile(best_x[None])[1][0]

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
    span = (p.high - p.low) if p.unit_range else 2.0 * max(abs(estimate), STEP_SCALE_FLOOR)
    return (hi - lo) > 0.5 * span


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
        return self._grid_posterior(rng)

    def _filtered_posterior(self, rng: np.random.Generator) -> np.ndarray:
        """Draws from the forward filter's posterior: its maximum, then importance resampling around it.

        Proposals: a Student-t (4 degrees of freedom) around the maximum with twice the spread of the
        normal approximation there (the curvature, floored where the data leave a direction free),
        kept inside the valid ranges; weights: likelihood over proposal density.
        """
        names = self.free
        lows = np.array([BY_NAME[n].low for n in names])
        highs = np.array([BY_NAME[n].high for n in names])
        message = self.action > 0
        correct = (self.action == 1) | (self.action == self.context + 2)
        day_class = np.where(message, np.where(correct, 1, 2), 0)

        def loglik(x: np.ndarray) -> float:
            v = dict(zip(names, np.clip(x, lows, highs)))
            a, b, c = (v.get(n, self.fixed.get(n, 0.0)) for n in DROPOUT)
            return leave_loglik_filtered(day_class, self.stay, self.leave, a, b, c, self.dynamics)

        starts = [np.array([BY_NAME[n].value(self.dynamics) for n in names]), 0.5 * (lows + highs)]
        start = max(starts, key=loglik)  # Nelder-Mead from the likelier of the config's values and the middle
        best = optimize.minimize(lambda x: -loglik(x), start, method="Nelder-Mead", bounds=list(zip(lows, highs)),
                                 options={"xatol": 1e-4, "fatol": 1e-3, "maxiter": 300})
        x0 = np.clip(best.x, lows, highs)
        step = 1e-3 * (highs - lows)
        centre = np.clip(x0, lows + 2 * step, highs - 2 * step)
        hess = -_hessian(loglik, centre, step)
        vals, vecs = np.linalg.eigh(0.5 * (hess + hess.T))
        floor = 1.0 / (0.25 * (highs - lows).max()) ** 2  # a free direction: spread a quarter of the range
        cov = (vecs / np.maximum(vals, floor)) @ vecs.T * 4.0
        chol = np.linalg.cholesky(cov + 1e-12 * np.eye(len(names)))
        proposals: list[np.ndarray] = []
        dens: list[np.ndarray] = []
        while sum(len(x) for x in proposals) < PROPOSALS:
            z = rng.standard_normal((PROPOSALS, len(names)))
            w = np.sqrt(rng.chisquare(4, PROPOSALS) / 4)[:, None]
            x = x0 + (z / w) @ chol.T
            inside = np.all((x >= lows) & (x <= highs), axis=1)
            u = np.linalg.solve(chol, (x - x0).T).T
            proposals.append(x[inside][: PROPOSALS])
            dens.append((-(len(names) + 4) / 2 * np.log1p((u**2).sum(axis=1) / 4))[inside][: PROPOSALS])
        xs = np.concatenate(proposals)[:PROPOSALS]
        logq = np.concatenate(dens)[:PROPOSALS]
        ll = np.array([loglik(x) for x in xs])
        logw = ll - logq
        w = np.exp(logw - logw.max())
        w /= w.sum()
        self.effective_samples = float(1.0 / np.sum(w**2))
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
    sc = _StepCounts(panel, fixed)
    x, beta = sc.solve()
    mean = sc.mean(x, beta)
    resid = sc.y - mean
    names = tuple(sc.free_h) + tuple(LINEAR[i] for i in sc.free_lin)
    theta = np.concatenate([x, beta])
    J = sc.jacobian(x, beta)
    informed = _identified_in_data(J)
    n_part = panel.n
    A = J.T @ J
    A_inv = np.linalg.pinv(A, rcond=1e-12)
    scores = np.zeros((n_part, J.shape[1]))
    np.add.at(scores, sc.rows, J * resid[:, None])
    cov = A_inv @ (scores.T @ scores) @ A_inv * (n_part / max(1, n_part - 1))
    tq = float(stats.t.ppf(0.975, max(1, n_part - 1)))
    dof = max(1, resid.size - len(names))
    residual_sd = float(np.sqrt(np.sum(resid**2) / dof))
    for j, name in enumerate(names):
        p = BY_NAME[name]
        se = float(np.sqrt(max(cov[j, j], 0.0)))
        raw = float(theta[j])
        lo, hi = (min(max(v, p.low), p.high) for v in (raw - tq * se, raw + tq * se))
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
            s, se = _noise_sd(panel, sc, world, mean, residual_sd, rng)
            noise = (s, se)
            lo, hi = max(0.0, s - 1.96 * se), s + 1.96 * se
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
    if samples.size:
        for j, name in enumerate(lv.free):
            lo, med, hi = (float(v) for v in np.quantile(samples[:, j], [0.025, 0.5, 0.975]))
            identified = not _wide(name, lo, hi, med)
            estimates[name] = Estimate(name, med, lo, hi, identified,
                                       note="" if identified else "the log's leaving days do not pin it down"
                                       + _why_not(name, panel))
        if samples.shape[1] > 1:
            _trade_offs(estimates, tuple(lv.free), np.cov(samples.T))
    for name in DROPOUT:
        if name in fixed:
            estimates[name] = Estimate(name, float(fixed[name]), float(fixed[name]), float(fixed[name]), True, True)
    world = with_values(world, {n: estimates[n].estimate for n in DROPOUT if estimates[n].identified})
    for name, e in estimates.items():
        if not e.identified and not e.fixed:
            notes.append(f"{BY_NAME[name].label} ({name}) is not identified by this log: the fitted world keeps the "
                         f"config's value {BY_NAME[name].value(dynamics):g}")
    full_mean = np.full(panel.reward.shape, np.nan)
    full_mean[sc.mask] = mean
    ordered = {p.name: estimates[p.name] for p in PARAMETERS if p.name in estimates}
    return Fit(ordered, world, dynamics, panel, names, theta, cov, noise, tuple(lv.free), samples, full_mean,
               residual_sd, notes, seed)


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


def _noise_sd(panel: PanelLog, sc: _StepCounts, world: DynamicsConfig, mean: np.ndarray, residual_sd: float,
              rng: np.random.Generator, quiet: int = 8, loud: int = 16) -> tuple[float, float]:
    """The step-noise sd: the residual variance less the latent noise's share (replays without step noise)."""
    both = sc.mask

    def residual_var(worlds: list[DynamicsConfig]) -> np.ndarray:
        rep = replay(panel, worlds, rng)
        fitted = np.full(panel.reward.shape, np.nan)
        fitted[both] = mean
        same = both[None] & ~np.isnan(rep.reward)
        dev = np.where(same, rep.reward - fitted[None], 0.0)
        return (dev**2).sum(axis=(1, 2)) / np.maximum(1, same.sum(axis=(1, 2)))

    silent = with_values(world, {"step_noise_sd": 0.0})
    latent = float(np.mean(residual_var([silent] * quiet)))
    s = float(np.sqrt(max(0.0, residual_sd**2 - latent)))
    again = residual_var([with_values(world, {"step_noise_sd": s})] * loud)
    spread = np.sqrt(np.clip(again - latent, 0.0, None))
    return s, float(np.std(spread, ddof=1)) if loud > 1 else 0.0
