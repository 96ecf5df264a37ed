"""How big must the MRT be? Fit precision, the power of its primary analysis, and the study's return, by size.

For each candidate MRT size ``N`` (participants of round 0, over the design's episode length),
``reps`` MRTs are simulated in the design's world (:func:`.synthetic.simulate_mrt`) and

* **fitted** (:func:`.fit.fit_log`): per parameter the median 95%-interval width, the median
  absolute error against the world's value and the share of MRTs that identify it;
* **analysed** as MRTs usually are: the marginal proximal effect of sending a message (any of the
  three) on the day's step count by weighted and centred least squares (Boruvka et al. 2018):
  ``Y = a0 + a1 day + (A - p) beta``, ``A`` whether a message was sent, ``p`` its randomisation
  probability, weights 1 (the probability is constant), a participant-clustered sandwich
  variance and a two-sided ``t`` test on ``N - 3`` degrees of freedom at level ``alpha``. The
  simulated power is the share of MRTs that reject.
* Beside it, the closed-form MRT sample-size formula (Liao et al. 2016): power
  ``1 - F'(F^{-1}_{1, N-q-1}(1 - alpha); 1, N-q-1, lambda)`` with the noncentral ``F'`` and
  ``lambda = N T p (1 - p) d^2``, ``d`` the standardised proximal effect (the effect over the
  residual sd, both from one large simulated MRT). Its assumptions - a proximal effect constant
  over the days, a constant randomisation probability, every participant available every day - hold
  in a world without habituation (both habituation parameters 0) and without disengagement (the
  increment 0); elsewhere the formula is marked not applicable and only the simulated power is given.

:func:`smallest_size` names the smallest size meeting the designer's targets. The study's return
against MRT size is a sweep's vary-curve (``schedule.mrt_size``) and is run by the caller
(``bots mrt-size --returns``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import stats

from ..config import NUM_ACTIONS, StudyConfig
from .data import PanelLog
from .fit import fit_log
from .model import PARAMETERS
from .synthetic import simulate_mrt

ALPHA = 0.05
CONTROLS = 2  # intercept and day in the WCLS model (q)
TRUTH_PARTICIPANTS = 2000


@dataclass
class WCLS:
    """The proximal-effect estimate of one MRT: ``beta``, its sandwich ``se``, the ``t`` statistic and ``p_value``."""

    beta: float
    se: float
    t: float
    p_value: float
    df: int


def message_probability(config: StudyConfig) -> float:
    """The MRT's probability of sending some message (actions 1..3)."""
    probs = config.policy.mrt_action_probabilities
    p = np.full(NUM_ACTIONS, 1.0 / NUM_ACTIONS) if probs is None else np.asarray(probs, dtype=float)
    return float(1.0 - p[0])


def wcls(panel: PanelLog, p: float) -> WCLS:
    """Weighted and centred least squares for the marginal proximal effect of a message (weights 1: ``p`` constant)."""
    m = panel.observed
    y = panel.reward[m]
    rows = np.nonzero(m)[0]
    day = np.nonzero(m)[1].astype(float)
    a = (panel.action[m] > 0).astype(float)
    X = np.column_stack([np.ones_like(y), day / max(1.0, panel.days), a - p])
    bread = np.linalg.pinv(X.T @ X)
    coef = bread @ X.T @ y
    resid = y - X @ coef
    scores = np.zeros((panel.n, X.shape[1]))
    np.add.at(scores, rows, X * resid[:, None])
    n = panel.n
    cov = bread @ (scores.T @ scores) @ bread * n / max(1, n - X.shape[1])
    se = float(np.sqrt(max(cov[2, 2], 0.0)))
    df = max(1, n - CONTROLS - 1)
    t = float(coef[2] / se) if se > 0 else float("inf") * np.sign(coef[2])
    return WCLS(float(coef[2]), se, t, float(2 * stats.t.sf(abs(t), df)), df)


def formula_power(n: int, days: int, p: float, d: float, alpha: float = ALPHA, controls: int = CONTROLS) -> float:
    """Liao et al. (2016): the power of the proximal-effect test with ``n`` participants and standardised effect ``d``."""
    df2 = n - controls - 1
    if df2 < 1:
        return float("nan")
    lam = n * days * p * (1 - p) * d**2
    crit = stats.f.ppf(1 - alpha, 1, df2)
    return float(stats.ncf.sf(crit, 1, df2, lam))


def formula_applies(config: StudyConfig) -> tuple[bool, list[str]]:
    """Whether the closed-form formula's assumptions hold in the design's world, and which fail."""
    dyn = config.dynamics
    why = []
    if dyn.habituation_increment > 0 or dyn.habituation_decay > 0:
        why.append("habituation changes the effect of a message over the days")
    if dyn.disengagement_increment > 0:
        why.append("participants may disengage, so not every participant is available every day")
    return not why, why


def standardised_effect(config: StudyConfig, seed: int) -> tuple[float, float, float]:
    """``(effect, residual sd, d)`` of the marginal proximal effect, from one large simulated MRT."""
    panel = simulate_mrt(config.dynamics, TRUTH_PARTICIPANTS, config.schedule.episode_length, seed).panel
    res = wcls(panel, message_probability(config))
    m = panel.observed
    y = panel.reward[m]
    day = np.nonzero(m)[1].astype(float)
    a = (panel.action[m] > 0).astype(float)
    X = np.column_stack([np.ones_like(y), day / max(1.0, panel.days), a - message_probability(config)])
    resid = y - X @ np.linalg.lstsq(X, y, rcond=None)[0]
    sd = float(np.std(resid))
    return res.beta, sd, res.beta / sd if sd > 0 else float("inf")


@dataclass
class SizeRow:
    """One MRT size: fit precision per parameter, the simulated power (and its MC error), the formula's power."""

    participants: int
    reps: int
    width: dict[str, float]
    error: dict[str, float]
    identified: dict[str, float]
    power: float
    power_se: float
    formula: float | None
    seconds_per_fit: float
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"participants": self.participants, "reps": self.reps, "median_interval_width": self.width,
                "median_abs_error": self.error, "identified_share": self.identified, "power": self.power,
                "power_se": self.power_se, "formula_power": self.formula, "seconds_per_fit": self.seconds_per_fit,
                **self.extra}

    @classmethod
    def from_dict(cls, record: dict) -> SizeRow:
        """The row :meth:`to_dict` wrote (a job's result, a JSON file)."""
        r = dict(record)
        return cls(r.pop("participants"), r.pop("reps"), r.pop("median_interval_width"), r.pop("median_abs_error"),
                   r.pop("identified_share"), r.pop("power"), r.pop("power_se"), r.pop("formula_power"),
                   r.pop("seconds_per_fit"), r)


def size_curve(config: StudyConfig, sizes: list[int], reps: int = 20, seed: int = 0, fit: bool = True,
               on_progress=None) -> dict:
    """Each size's :class:`SizeRow` and the formula's applicability; deterministic given ``seed``."""
    import time

    p = message_probability(config)
    effect, sd, d = standardised_effect(config, seed + 999_983)
    applies, why = formula_applies(config)
    rows = []
    days = config.schedule.episode_length
    for k, n in enumerate(sizes):
        widths: dict[str, list[float]] = {q.name: [] for q in PARAMETERS}
        errors: dict[str, list[float]] = {q.name: [] for q in PARAMETERS}
        ident: dict[str, list[bool]] = {q.name: [] for q in PARAMETERS}
        rejects = []
        spent = 0.0
        for r in range(reps):
            panel = simulate_mrt(config.dynamics, n, days, seed + 1000 * k + r).panel
            rejects.append(wcls(panel, p).p_value < ALPHA)
            if fit and panel.observed.sum() >= 40 and panel.n >= 4:
                t0 = time.perf_counter()
                f = fit_log(panel, config.dynamics, seed=seed + r)
                spent += time.perf_counter() - t0
                for q in PARAMETERS:
                    e = f.estimates[q.name]
                    if e.fixed:
                        continue
                    widths[q.name].append(e.hi95 - e.lo95)
                    errors[q.name].append(abs(e.estimate - q.value(config.dynamics)))
                    ident[q.name].append(e.identified)
            if on_progress:
                on_progress((k * reps + r + 1) / (len(sizes) * reps))
        power = float(np.mean(rejects))
        rows.append(SizeRow(n, reps, {q: float(np.median(v)) for q, v in widths.items() if v},
                            {q: float(np.median(v)) for q, v in errors.items() if v},
                            {q: float(np.mean(v)) for q, v in ident.items() if v}, power,
                            float(np.sqrt(power * (1 - power) / reps)),
                            formula_power(n, days, p, d) if applies else None,
                            spent / reps if fit else 0.0))
    return {"sizes": rows, "effect": effect, "residual_sd": sd, "standardised_effect": d,
            "message_probability": p, "formula_applies": applies, "formula_not_applicable_because": why}


MAX_SIZES, MAX_SIZE = 20, 100_000  # the most candidate sizes, and the largest MRT, one calculation takes


def parse_sizes(text: str) -> list[int]:
    """``"10,20,40"`` as sorted distinct sizes; ``ValueError`` saying the allowed form and range."""
    try:
        sizes = sorted({int(x) for x in str(text).split(",") if x.strip()})
    except ValueError:
        raise ValueError("give participant counts separated by commas, e.g. 10,20,40,80") from None
    if not sizes or len(sizes) > MAX_SIZES or sizes[0] < 4 or sizes[-1] > MAX_SIZE:
        raise ValueError(f"1 to {MAX_SIZES} sizes, each 4 to {MAX_SIZE} participants")
    return sizes


def smallest_size(rows: list[SizeRow], power: float | None = None, identified: float | None = None) -> int | None:
    """The smallest size whose simulated power reaches ``power`` and whose every parameter is identified in at
    least ``identified`` of the MRTs (targets left None are not required); None when no size meets them."""
    for row in sorted(rows, key=lambda r: r.participants):
        if power is not None and row.power < power:
            continue
        if identified is not None and (not row.identified or min(row.identified.values()) < identified):
            continue
        return row.participants
    return None
