"""What a simulated study produces, for every method alike: one :class:`RoundResult` per round and a :class:`StudyResult`.

BOTS and TS rounds (:mod:`.simulated`) and the deep-RL baselines' rounds
(``bots_engine.baselines.rl_study``) yield the same :class:`RoundResult`, so summaries, CSV tables,
charts and comparisons treat every method alike. :func:`study_metrics` is the one definition of
the per-study metrics (docs/method.md §6) and :func:`finish_study` the one way a list of rounds
becomes a :class:`StudyResult`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import cast

import numpy as np

from ..config import StudyConfig
from .core import Recommendation, RoundProposal
from .episode import CohortTrajectory

RECOMMENDATION_ROUND = 1_000_000  # seed stream index for scoring the recommendation on fresh participants


@dataclass
class RoundResult:
    """One finished round of a simulated study."""

    repetition: int
    proposal: RoundProposal
    trajectory: CohortTrajectory
    best_value: float | None  # best return observed so far among BO/Sobol participants
    best_values: np.ndarray | None  # its parameter values
    cumulative_mean_return: float  # study-average return over all participants so far
    timings: dict[str, float]

    @property
    def round_index(self) -> int:
        return self.proposal.round_index

    @property
    def phase(self) -> str:
        return self.proposal.phase

    @property
    def returns(self) -> np.ndarray:
        return self.trajectory.returns

    @property
    def mean_return(self) -> float:
        return float(self.returns.mean())


@dataclass
class StudyResult:
    """A finished simulated study (one repetition) and its metrics."""

    config: StudyConfig
    repetition: int
    rounds: list[RoundResult]
    recommendation: Recommendation | None  # None for the deep-RL baselines (their final policy is scored instead)
    recommended_return: float
    wall_seconds: float
    metrics: dict = field(default_factory=dict)

    @property
    def returns(self) -> np.ndarray:
        return np.concatenate([r.returns for r in self.rounds])


def study_metrics(rounds: list[RoundResult]) -> dict:
    """The metrics of one study from its rounds (docs/method.md §6); every value is a plain float or list."""
    returns = np.concatenate([r.returns for r in rounds])
    disengaged = np.concatenate([r.trajectory.disengaged for r in rounds])
    counts = cast(np.ndarray, sum(r.trajectory.action_counts() for r in rounds))  # a study has rounds
    later = [r.returns for r in rounds if r.round_index > 0]
    late = returns[-max(1, returns.size // 5):]
    return {
        "study_average_return": float(returns.mean()),
        # the same average without round 0 (the MRT of a BOTS study), for figures that leave it out
        "post_mrt_average_return": float(np.concatenate(later).mean()) if later else float("nan"),
        # the last 20% of participants: where a learning method has got to (unlimited-episode runs)
        "late_average_return": float(late.mean()),
        "per_round_mean_return": [r.mean_return for r in rounds],
        "final_round_return": rounds[-1].mean_return,
        "disengagement_rate": float(disengaged.mean()),
        "action_mix": (counts / max(1, counts.sum())).tolist(),
        "participants": int(returns.size),
    }


def finish_study(config: StudyConfig, repetition: int, rounds: list[RoundResult], recommendation: Recommendation | None,
                 recommended_return: float, started: float) -> StudyResult:
    """The :class:`StudyResult` of finished rounds, with their metrics (``started``: ``time.perf_counter()``)."""
    metrics = study_metrics(rounds)
    metrics["recommended_return"] = recommended_return
    return StudyResult(config, repetition, rounds, recommendation, recommended_return, time.perf_counter() - started,
                       metrics)
