"""The class ceiling: the best return the configured xTS parameter class reaches from the MRT prior.

The DP optimum (:mod:`bots_engine.environment.ceiling`) is what *any* policy could reach knowing
the dynamics. A BOTS study cannot get there: it searches the parameters of extended Thompson
sampling (the biases β, and σ where the space has them), and every participant starts from the
prior the MRT gave. The class ceiling is the best a participant can expect under that class and
that prior - the target a method's participants are measured against (docs/method.md §7).

Estimate, for each of ``mrt_draws`` simulated MRTs (the study's own round 0 at repetitions
0, 1, ...):

1. *dense search* - ``search_points`` scrambled Sobol points of the parameter cube, each run on
   ``search_participants`` simulated participants; every point meets the same random draws
   (common random numbers: one seed for all, so differences between points are not noise);
2. *local refinement* - ``refine_steps`` rounds around the ``refine_points`` best so far, each
   parent with ``children`` Gaussian perturbations whose scale halves every round, all on
   ``refine_participants`` participants with common random numbers (a new seed each round, so the
   search does not fit one sample);
3. *evaluation* - the best point of the refinement on ``evaluation_participants`` *fresh*
   participants: its mean return and standard error.

The reported ``value`` is the mean of the per-draw evaluations and ``se`` its standard error
(evaluation noise of each draw, combined); ``per_draw`` shows how much the MRT outcome matters.
Because the final figure is an unbiased estimate of the return *at the chosen point*, it is a
lower bound of the class's true best (up to its standard error), never inflated by picking the
maximum of noisy scores. It is computed with the MRT prior held fixed: under ``prior_mode =
"update"`` later participants start from priors refitted to more data, so such a study's
participants can exceed it.

:meth:`ClassCeiling.study_bound` turns it into a bound on the primary metric (the average over all
participants): the MRT and Sobol rounds' own mean returns for their participants and the ceiling
for every later one - what the schedule's first two rounds cost.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import cast

import numpy as np

from ..common import SeedStream
from ..config import ScheduleConfig, StudyConfig
from ..optimisation.acquisition import sobol_points
from ..optimisation.space import make_space
from ..policy.thompson import GaussianPrior
from .core import RoundOutcome, Study, round_seed
from .episode import run_cohort
from .simulated import simulate_round

CEILING_STREAM = SeedStream.CEILING  # 4: the seed stream of the class-ceiling search


@dataclass(frozen=True)
class CeilingSettings:
    """How hard the class ceiling searches (defaults: ~2 minutes of one core for the default study)."""

    mrt_draws: int = 2
    search_points: int = 256
    search_participants: int = 32
    refine_points: int = 6
    children: int = 6
    refine_steps: int = 4
    refine_scale: float = 0.08
    refine_participants: int = 96
    evaluation_participants: int = 1000

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if value <= 0:
                raise ValueError(f"{name} must be positive, got {value}")


QUICK = CeilingSettings(mrt_draws=1, search_points=32, search_participants=8, refine_points=2, children=3,
                        refine_steps=2, refine_participants=16, evaluation_participants=64)
"""A coarse ceiling for tests and previews (seconds, with a wide error)."""


@dataclass(frozen=True)
class ClassCeiling:
    """The class ceiling of a config, in return units (total daily steps per participant)."""

    value: float  # mean return of the best parameters found, on fresh participants (mean over MRT draws)
    se: float  # its standard error
    values: dict[str, float]  # the best parameters of the first MRT draw
    per_draw: tuple[float, ...]
    mrt_mean: float  # the MRT participants' mean return (mean over draws)
    sobol_mean: float  # the Sobol round's participants' mean return (mean over draws)
    evaluations: int  # simulated participant-episodes the search used
    settings: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        out = asdict(self)
        out["per_draw"] = list(self.per_draw)
        return out

    @classmethod
    def from_dict(cls, data: dict) -> "ClassCeiling":
        data = dict(data)
        data["per_draw"] = tuple(data["per_draw"])
        return cls(**data)

    def study_bound(self, schedule: ScheduleConfig) -> float:
        """The all-participant average of ``schedule`` if every participant after the Sobol round reached ``value``.

        The MRT and Sobol rounds keep their own simulated means: what the first two rounds cost.
        """
        sizes = schedule.round_sizes
        first = self.mrt_mean * sizes[0] + (self.sobol_mean * sizes[1] if len(sizes) > 1 else 0.0)
        return float((first + self.value * sum(sizes[2:])) / schedule.total_participants)

    def summary(self, schedule: ScheduleConfig) -> str:
        return (f"class ceiling {self.value:.1f} (SE {self.se:.1f}) per participant from the MRT prior; with the MRT "
                f"({self.mrt_mean:.0f}) and Sobol ({self.sobol_mean:.0f}) rounds of {schedule.label}, the "
                f"all-participant average is bounded near {self.study_bound(schedule):.1f}")


def _evaluate(config: StudyConfig, prior: GaussianPrior, unit: np.ndarray, participants: int, seed: int) -> np.ndarray:
    """Returns ``(K, participants)`` of the points ``unit (K, d)``; each point meets the same random draws."""
    space = make_space(config.policy)
    beta, noise = space.xts_settings(space.from_unit(np.atleast_2d(unit)))
    out = np.empty((beta.shape[0], participants))
    for k in range(beta.shape[0]):
        traj = run_cohort(config.dynamics, config.schedule.episode_length, np.random.default_rng(seed), prior=prior,
                          beta=np.repeat(beta[k:k + 1], participants, axis=0),
                          noise_sd=np.repeat(noise[k:k + 1], participants, axis=0),
                          probability_nodes=config.policy.probability_nodes)
        out[k] = traj.returns
    return out


def _first_rounds(config: StudyConfig, repetition: int) -> tuple[GaussianPrior, float, float]:
    """The MRT prior of the study's round 0 at ``repetition``, and the MRT and Sobol rounds' mean returns."""
    study = Study(config.model_copy(update={"optimiser": config.optimiser.model_copy(update={"method": "turbo-qei"})}),
                  repetition)
    means = []
    for _ in range(min(2, config.schedule.num_rounds)):
        proposal = study.ask()
        traj = simulate_round(study.config, proposal, repetition)
        study.tell(RoundOutcome.from_trajectory(traj))
        means.append(float(traj.returns.mean()))
    return cast(GaussianPrior, study.mrt_prior), means[0], means[-1]  # set by round 0, the MRT


def ceiling_steps(settings: CeilingSettings | None = None) -> int:
    """How many steps :func:`class_ceiling` reports through ``on_step``: per MRT draw, the search, each refinement
    step and the fresh evaluation."""
    s = settings or CeilingSettings()
    return s.mrt_draws * (s.refine_steps + 2)


def class_ceiling(config: StudyConfig, settings: CeilingSettings | None = None,
                  on_step: Callable[[int, int], None] | None = None) -> ClassCeiling:
    """The class ceiling of ``config``'s parameter space and dynamics (see the module docstring).

    Deterministic from ``config.seed``; the method of ``config`` does not matter (the MRT and
    Sobol rounds are the same for every BOTS method). ``on_step(done, total)`` is called after each
    of the :func:`ceiling_steps` steps (progress; an exception it raises stops the search).
    """
    s = settings or CeilingSettings()
    total, done = ceiling_steps(s), 0

    def advance() -> None:
        nonlocal done
        done += 1
        if on_step is not None:
            on_step(done, total)

    space = make_space(config.policy)
    per_draw, fresh_se, mrt, sobol, best_values = [], [], [], [], None
    used = 0
    for draw in range(s.mrt_draws):
        prior, mrt_mean, sobol_mean = _first_rounds(config, draw)
        mrt.append(mrt_mean)
        sobol.append(sobol_mean)

        def seed_of(stage: int, draw=draw) -> int:
            return round_seed(config.seed, draw, stage, CEILING_STREAM)

        points = sobol_points(s.search_points, space.dim, seed_of(0))
        scores = _evaluate(config, prior, points, s.search_participants, seed_of(1)).mean(axis=1)
        used += points.shape[0] * s.search_participants
        advance()
        order = np.argsort(-scores, kind="stable")[: s.refine_points]
        parents = points[order]
        rng = np.random.default_rng(seed_of(2))
        for step in range(s.refine_steps):
            scale = s.refine_scale / 2**step
            kids = parents[:, None, :] + scale * rng.standard_normal((parents.shape[0], s.children, space.dim))
            pool = np.concatenate([parents, np.clip(kids.reshape(-1, space.dim), 0.0, 1.0)])
            pool_scores = _evaluate(config, prior, pool, s.refine_participants, seed_of(3 + step)).mean(axis=1)
            used += pool.shape[0] * s.refine_participants
            parents = pool[np.argsort(-pool_scores, kind="stable")[: s.refine_points]]
            advance()
        best = parents[0]
        fresh = _evaluate(config, prior, best[None], s.evaluation_participants, seed_of(99))[0]
        used += s.evaluation_participants
        advance()
        per_draw.append(float(fresh.mean()))
        fresh_se.append(float(fresh.std(ddof=1) / np.sqrt(fresh.size)) if fresh.size > 1 else float("nan"))
        if best_values is None:
            best_values = dict(zip(space.names, map(float, space.from_unit(best[None])[0])))
    value = float(np.mean(per_draw))
    se = float(np.sqrt(np.sum(np.square(fresh_se))) / len(fresh_se))
    return ClassCeiling(value, se, best_values or {}, tuple(per_draw), float(np.mean(mrt)), float(np.mean(sobol)),
                        used, asdict(s))
