"""The decision a comparison supports: does a design beat the reference (standard TS), by how much, how sure is that?

A *verdict* is read from paired differences - the design's study-average return minus the
reference's at the same repetition, where both met the same MRT cohort and the same random
streams (common random numbers) - so the noise both share cancels:

* the **gain**: the mean difference over ``n`` repetitions, its standard error ``sd / sqrt(n)``
  and its 95% interval ``mean ± t(0.975, n-1) se`` (Student's t);
* the **win share**: the share of repetitions in which the design did better;
* **P(gain > margin)**: the probability that the mean gain exceeds the designer's margin, under
  the flat-prior posterior of the mean (a Student t with ``n - 1`` degrees of freedom centred on
  the observed mean with scale ``se``). With margin 0 it is the probability that the design beats
  the reference at all;
* the **repetitions needed** for the interval to be ± a target half-width: the least ``n`` with
  ``t(0.975, n-1) sd / sqrt(n) <= width``, from the observed spread ``sd``. The default target is
  :data:`DEFAULT_RELATIVE_WIDTH` of the reference's mean return;
* a **Monte Carlo warning** when the interval cannot support a decision: one repetition (no
  interval), an interval that contains the margin (with the repetitions that would separate it if
  the gain is as observed), or an interval wider than the target.

:func:`separated_best` picks the best of several options only where the paired intervals
separate it from every rival, and names the tied options otherwise. ``benchmarks/verdict_coverage.py``
checks the interval's coverage and the repetitions-needed estimate against 400 repetitions.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

DEFAULT_MARGIN = 0.0  # in return units: "any gain"
DEFAULT_RELATIVE_WIDTH = 0.02  # the default target half-width: 2% of the reference's mean return
MAX_REPS_NEEDED = 100_000
STATUS_VERB = {"better": "beats", "worse": "does worse than", "undecided": "is not distinguishable from",
               "one repetition": "has one repetition against"}
STATUS_SHORT = {"better": "beats the reference", "worse": "worse than the reference",
                "undecided": "not distinguishable", "one repetition": "one repetition: no interval"}
"""A verdict's :attr:`Verdict.status` in words: as the verb of a sentence, and as a table cell."""


def format_probability(p: float) -> str:
    """``97.3%``; ``> 99.9%`` and ``< 0.1%`` where rounding would print a certainty; ``n/a`` for NaN."""
    if not math.isfinite(p):
        return "n/a"
    if p >= 0.9995:
        return "> 99.9%"
    if p < 0.0005:
        return "< 0.1%"
    return f"{p:.1%}"


def t_quantile(n: int) -> float:
    """``t(0.975, n - 1)``: the 95% two-sided Student-t multiplier for ``n >= 2`` values."""
    return float(stats.t.ppf(0.975, n - 1))


def reps_for_half_width(sd: float, width: float) -> int:
    """The least ``n >= 2`` with ``t(0.975, n-1) * sd / sqrt(n) <= width`` (capped at :data:`MAX_REPS_NEEDED`)."""
    if not (math.isfinite(sd) and math.isfinite(width)) or width <= 0:
        return MAX_REPS_NEEDED
    if sd <= 0:
        return 2
    n = max(2, math.ceil((1.96 * sd / width) ** 2))  # the normal answer, then up while the t multiplier is larger
    while n < MAX_REPS_NEEDED and t_quantile(n) * sd / math.sqrt(n) > width:
        n += 1 if n < 50 else max(1, n // 50)
    return min(n, MAX_REPS_NEEDED)


def probability_above(mean: float, se: float, n: int, margin: float) -> float:
    """P(true mean > margin) under the flat-prior posterior ``mean + se * t(n-1)``; NaN for fewer than 2 values."""
    if n < 2 or not math.isfinite(mean):
        return float("nan")
    if se <= 0:
        return 1.0 if mean > margin else 0.0
    return float(stats.t.sf((margin - mean) / se, n - 1))


@dataclass(frozen=True)
class Verdict:
    """What paired repetitions say about a design against the reference (see the module docstring)."""

    design: str
    reference: str
    differences: tuple[float, ...]  # design minus reference, repetition by repetition
    reference_mean: float
    margin: float = DEFAULT_MARGIN
    target_width: float | None = None  # None: DEFAULT_RELATIVE_WIDTH of the reference's mean

    @property
    def n(self) -> int:
        return len(self.differences)

    @property
    def gain(self) -> float:
        return float(np.mean(self.differences)) if self.n else float("nan")

    @property
    def sd(self) -> float:
        return float(np.std(self.differences, ddof=1)) if self.n > 1 else float("nan")

    @property
    def se(self) -> float:
        return self.sd / math.sqrt(self.n) if self.n > 1 else float("nan")

    @property
    def interval(self) -> tuple[float, float] | None:
        if self.n < 2:
            return None
        half = t_quantile(self.n) * self.se
        return self.gain - half, self.gain + half

    @property
    def half_width(self) -> float:
        ci = self.interval
        return float("nan") if ci is None else (ci[1] - ci[0]) / 2

    @property
    def win_share(self) -> float:
        return float(np.mean(np.asarray(self.differences) > 0)) if self.n else float("nan")

    @property
    def p_above_margin(self) -> float:
        return probability_above(self.gain, self.se, self.n, self.margin)

    @property
    def width(self) -> float:
        """The target half-width (the designer's, or the default share of the reference's mean)."""
        if self.target_width is not None:
            return float(self.target_width)
        return DEFAULT_RELATIVE_WIDTH * abs(self.reference_mean)

    @property
    def reps_needed(self) -> int | None:
        """Repetitions for a ± :attr:`width` interval from the observed spread (None with one repetition)."""
        return None if self.n < 2 else reps_for_half_width(self.sd, self.width)

    @property
    def reps_to_separate(self) -> int | None:
        """Repetitions for the interval to exclude the margin if the gain is as observed (None: already, or cannot)."""
        ci = self.interval
        if ci is None or not (ci[0] <= self.margin <= ci[1]):
            return None
        distance = abs(self.gain - self.margin)
        return reps_for_half_width(self.sd, distance) if distance > 0 else MAX_REPS_NEEDED

    @property
    def status(self) -> str:
        """``better`` / ``worse`` (the interval lies above / below the margin), ``undecided``, or ``one repetition``."""
        ci = self.interval
        if ci is None:
            return "one repetition"
        if ci[0] > self.margin:
            return "better"
        if ci[1] < self.margin:
            return "worse"
        return "undecided"

    def headline(self, unit: str = "", digits: int = 1) -> str:
        """One sentence a protocol can quote."""
        u = f" {unit}" if unit else ""
        if self.n < 2:
            return (f"{self.design} vs {self.reference}: a gain of {self.gain:+,.{digits}f}{u} in the one repetition run "
                    "- one repetition gives no interval and cannot tell the designs apart.")
        lo, hi = self.interval or (float("nan"), float("nan"))
        margin = "any gain" if self.margin == 0 else f"a gain above {self.margin:,.{digits}f}{u}"
        verb = STATUS_VERB[self.status]
        return (f"{self.design} {verb} {self.reference}: paired gain {self.gain:+,.{digits}f}{u} (95% interval "
                f"{lo:+,.{digits}f} to {hi:+,.{digits}f}), better in {self.win_share:.0%} of {self.n} repetitions; "
                f"P({margin}) {format_probability(self.p_above_margin)}.")

    def caveats(self, unit: str = "", digits: int = 1) -> list[str]:
        """Why the repetitions cannot support the decision yet, one clause each (empty when they can)."""
        u = f" {unit}" if unit else ""
        if self.n < 2:
            return ["one repetition cannot tell designs apart: run at least 3 repetitions for an interval, and the "
                    "repetitions needed will be estimated from their spread"]
        parts = []
        sep = self.reps_to_separate
        if sep is not None:
            reach = (f"about {sep:,} repetitions would separate it if the gain is as observed"
                     if sep < MAX_REPS_NEEDED else "no number of repetitions separates a gain this close to it")
            parts.append(f"the 95% interval contains the margin ({self.margin:,.{digits}f}{u}): {reach}")
        need = self.reps_needed
        if need is not None and need > self.n:
            parts.append(f"the interval is ± {self.half_width:,.{digits}f}{u} after {self.n} repetitions; ± "
                         f"{self.width:,.{digits}f}{u} needs about {need:,} (from the observed spread, sd "
                         f"{self.sd:,.{digits}f})")
        return parts

    def warning(self, unit: str = "", digits: int = 1) -> str | None:
        """The Monte Carlo warning (None when the interval supports the decision at the target width)."""
        parts = self.caveats(unit, digits)
        return ("Monte Carlo error: " + "; ".join(parts) + ".") if parts else None

    def convergence(self) -> list[dict]:
        """The gain's estimate and 95% interval after each repetition (from the second on), in repetition order."""
        d = np.asarray(self.differences, dtype=float)
        out = []
        for k in range(2, d.size + 1):
            m, s = float(d[:k].mean()), float(d[:k].std(ddof=1) / math.sqrt(k))
            half = t_quantile(k) * s
            out.append({"reps": k, "gain": m, "lo95": m - half, "hi95": m + half})
        return out

    def to_dict(self) -> dict:
        ci = self.interval
        return {"design": self.design, "reference": self.reference, "reps": self.n, "gain": self.gain, "se": self.se,
                "lo95": None if ci is None else ci[0], "hi95": None if ci is None else ci[1],
                "win_share": self.win_share, "margin": self.margin, "p_gain_above_margin": self.p_above_margin,
                "target_half_width": self.width, "reps_needed": self.reps_needed,
                "reps_to_separate": self.reps_to_separate, "status": self.status,
                "reference_mean": self.reference_mean, "differences": list(self.differences)}


def paired_verdict(design: str, values: Sequence[float], reference: str, reference_values: Sequence[float],
                   margin: float = DEFAULT_MARGIN, target_width: float | None = None) -> Verdict:
    """The verdict of ``values`` against ``reference_values``, paired by position (repetition ``r`` with ``r``)."""
    if len(values) != len(reference_values):
        raise ValueError(f"paired verdict: {len(values)} values against {len(reference_values)} reference values; "
                         "pair them by repetition first")
    a, b = np.asarray(values, dtype=float), np.asarray(reference_values, dtype=float)
    return Verdict(design, reference, tuple(float(x) for x in a - b), float(b.mean()) if b.size else float("nan"),
                   float(margin), target_width)


@dataclass(frozen=True)
class Pick:
    """The best of several options, or the options that cannot be told apart from it."""

    best: str | None  # None where the leader is not separated from every rival
    leader: str | None  # the option with the largest mean (None when nothing was measured)
    tied: tuple[str, ...]  # the leader and every option whose paired interval against it contains 0

    def describe(self) -> str:
        """The pick as a table cell: the best option, or ``not distinguishable: A, B`` naming the tied ones."""
        if self.leader is None:
            return "nothing measured"
        return self.best if self.best is not None else "not distinguishable: " + ", ".join(self.tied)


def separated_best(options: Mapping[str, Mapping[int, float]]) -> Pick:
    """The option with the largest mean, starred only if the 95% interval of its paired difference to each rival
    (on the repetitions both have) lies above 0.

    ``options``: label -> {repetition: value}. A rival sharing fewer than two repetitions with the leader
    cannot be separated from it.
    """
    means = {k: float(np.mean(list(v.values()))) for k, v in options.items() if v}
    if not means:
        return Pick(None, None, ())
    leader = max(means, key=lambda k: means[k])
    tied = [leader]
    for rival in means:
        if rival == leader:
            continue
        common = sorted(set(options[leader]) & set(options[rival]))
        if len(common) < 2:
            tied.append(rival)
            continue
        d = np.array([options[leader][r] - options[rival][r] for r in common])
        se = d.std(ddof=1) / math.sqrt(d.size)
        if d.mean() - t_quantile(d.size) * se <= 0:
            tied.append(rival)
    return Pick(leader if len(tied) == 1 else None, leader, tuple(tied))
