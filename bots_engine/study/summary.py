"""Summaries over repetitions: :class:`MeanSE` for one metric, :class:`StudySummary` for a whole design.

A summary is what ``summary.json`` holds, what ``bots run`` prints, what the dashboard shows and
what the result cache stores - one type for all of them, so a figure means the same everywhere.
The numbers are formatted here and nowhere else (:func:`format_number`, :meth:`MeanSE.format`).

Conventions: the standard error is the sample standard deviation over repetitions divided by
``sqrt(n)`` (0 for one repetition); the 95% interval of a mean is ``mean ± t(0.975, n-1) * se``
(Student's t: with the paper's 10 repetitions the half-width is 2.26 SE, not 1.96), undefined
for a single repetition.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import Any, cast

import numpy as np
from scipy import stats

from ..config import StudyConfig, effective_prior_mode
from ..environment.oracle import optimal_return
from ..methods import get_method
from .results import StudyResult


def format_number(x: float | None, digits: int = 1) -> str:
    """``2,597.0``; ``n/a`` for None or a non-finite value."""
    if x is None or not math.isfinite(float(x)):
        return "n/a"
    return f"{float(x):,.{digits}f}"


def format_percent(x: float | None, digits: int = 1) -> str:
    """``12.5%`` for 0.125; ``n/a`` for None or a non-finite value."""
    if x is None or not math.isfinite(float(x)):
        return "n/a"
    return f"{float(x):.{digits}%}"


@dataclass(frozen=True)
class MeanSE:
    """The mean of one metric over repetitions, with its standard error and the per-repetition values."""

    mean: float
    se: float
    n: int
    values: tuple[float, ...] = ()

    @classmethod
    def of(cls, values: Sequence[float] | np.ndarray) -> MeanSE:
        arr = np.asarray(values, dtype=float)
        se = float(arr.std(ddof=1) / np.sqrt(arr.size)) if arr.size > 1 else 0.0
        return cls(float(arr.mean()), se, int(arr.size), tuple(float(v) for v in arr))

    @property
    def ci95(self) -> tuple[float, float] | None:
        """``mean ± t(0.975, n-1) se``; None for fewer than two repetitions or a non-finite mean."""
        if self.n < 2 or not math.isfinite(self.mean):
            return None
        half = float(stats.t.ppf(0.975, self.n - 1)) * self.se
        return self.mean - half, self.mean + half

    def format(self, digits: int = 1, percent: bool = False) -> str:
        """``2,597.0 ± 10.9`` (``n/a`` when the mean is not finite; no ``±`` for one repetition)."""
        fmt = format_percent if percent else format_number
        if self.n < 2 or not math.isfinite(self.mean):
            return fmt(self.mean, digits)
        return f"{fmt(self.mean, digits)} ± {fmt(self.se, digits)}"

    def to_dict(self) -> dict:
        ci = self.ci95
        return {"mean": self.mean, "se": self.se, "n": self.n, "per_rep": list(self.values),
                "ci95": None if ci is None else list(ci)}

    @classmethod
    def from_dict(cls, data: dict) -> MeanSE:
        values = tuple(float(v) for v in data.get("per_rep", ()))
        return cls(float(data["mean"]), float(data["se"]), int(data.get("n", len(values))), values)


_METRICS = ("study_average_return", "post_mrt_average_return", "late_average_return", "final_round_return",
            "recommended_return", "disengagement_rate")


@dataclass(frozen=True)
class StudySummary:
    """A design's results over repetitions (``summary.json``); returns are participants' total daily step counts."""

    name: str
    method: str
    space: str
    prior_mode: str
    schedule: str
    participants: int
    reps: int
    seed: int
    study_average_return: MeanSE
    post_mrt_average_return: MeanSE
    late_average_return: MeanSE
    final_round_return: MeanSE
    recommended_return: MeanSE
    disengagement_rate: MeanSE
    action_mix: list[float]
    per_round_mean_return: list[float]
    optimal_return: float | None
    wall_seconds: float
    seconds_per_study: float
    extra: dict = field(default_factory=dict)  # keys written by later versions, kept as they are

    @property
    def label(self) -> str:
        return get_method(self.method).label

    def to_dict(self) -> dict:
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "extra":
                continue
            out[f.name] = v.to_dict() if isinstance(v, MeanSE) else v
        return {**out, **self.extra}

    @classmethod
    def from_dict(cls, data: dict) -> StudySummary:
        names = {f.name for f in fields(cls)} - {"extra"}
        kw: dict[str, Any] = {k: (MeanSE.from_dict(data[k]) if k in _METRICS else data.get(k)) for k in names}
        return cls(**kw, extra={k: v for k, v in data.items() if k not in names})

    def table_rows(self) -> list[tuple[str, str]]:
        """(label, value) rows: what ``bots run`` prints."""
        return [
            ("method", self.method), ("space", self.space), ("prior mode", self.prior_mode), ("schedule", self.schedule),
            ("reps", str(self.reps)),
            ("study-average return", self.study_average_return.format()),
            ("final-round return", self.final_round_return.format()),
            ("last 20% of participants", self.late_average_return.format()),
            ("recommended return", self.recommended_return.format()),
            ("disengagement rate", format_number(self.disengagement_rate.mean, 3)),
            ("optimal return", format_number(self.optimal_return)),
            *self._ceiling_rows(),
            ("wall seconds", format_number(self.wall_seconds)),
        ]

    def _ceiling_rows(self) -> list[tuple[str, str]]:
        c = self.extra.get("class_ceiling")
        if not c:
            return []
        return [("class ceiling", f"{format_number(c['value'])} ± {format_number(c['se'])}"),
                ("class bound (all participants)", f"{format_number(c['study_bound'])} (reached "
                                                   f"{format_percent(c['share_of_bound'])})")]


def summarise(config: StudyConfig, results: list[StudyResult], wall_seconds: float | None = None) -> StudySummary:
    """Means and standard errors over the repetitions ``results`` of one design."""
    per_round = np.array([r.metrics["per_round_mean_return"] for r in results])
    return StudySummary(
        name=config.name, method=config.optimiser.method, space=config.policy.space,
        prior_mode=effective_prior_mode(config), schedule=config.schedule.label,
        participants=config.schedule.total_participants, reps=len(results), seed=config.seed,
        **cast("dict[str, Any]", {m: MeanSE.of([r.metrics[m] for r in results]) for m in _METRICS}),
        action_mix=np.mean([r.metrics["action_mix"] for r in results], axis=0).tolist(),
        per_round_mean_return=per_round.mean(axis=0).tolist(),
        optimal_return=optimal_return(config.dynamics, config.schedule.episode_length),
        wall_seconds=float(sum(r.wall_seconds for r in results) if wall_seconds is None else wall_seconds),
        seconds_per_study=float(np.mean([r.wall_seconds for r in results])),
    )
