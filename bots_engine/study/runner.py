"""Simulated studies: step through rounds, run repetitions in parallel, summarise (SPEC section 5).

:func:`iterate_study` yields one :class:`RoundResult` per round, so a caller (the dashboard, the CLI)
can show progress round by round. :func:`run_study` runs one repetition to the end and scores the
final recommendation on fresh simulated participants; :func:`run_repetitions` runs many in worker
processes. Every random draw is seeded from ``(seed, repetition, round, stream)``, so results are
identical bit for bit whatever the number of workers.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field

import numpy as np

from ..config import RL_METHODS, StudyConfig
from ..environment.oracle import optimal_return
from .core import PHASE_MRT, Recommendation, RoundOutcome, RoundProposal, Study, round_seed
from .episode import CohortTrajectory, run_cohort

RECOMMENDATION_ROUND = 1_000_000  # seed stream index for scoring the recommendation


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


def simulate_round(config: StudyConfig, proposal: RoundProposal, repetition: int) -> CohortTrajectory:
    """Simulated participants for one proposed round."""
    rng = np.random.default_rng(round_seed(config.seed, repetition, proposal.round_index, 1))
    common = dict(probability_nodes=config.policy.probability_nodes)
    if proposal.phase == PHASE_MRT:
        return run_cohort(config.dynamics, config.schedule.episode_length, rng,
                          action_probabilities=proposal.action_probabilities, num_participants=proposal.size, **common)
    return run_cohort(config.dynamics, config.schedule.episode_length, rng, prior=proposal.prior, beta=proposal.beta,
                      noise_sd=proposal.noise_sd, **common)


def iterate_study(config: StudyConfig, repetition: int = 0, study: Study | None = None) -> Iterator[RoundResult]:
    """Run the study round by round, yielding each finished round (any method, deep-RL baselines included)."""
    if config.optimiser.method in RL_METHODS:
        from ..baselines.rl_study import iterate_rl_study

        yield from iterate_rl_study(config, repetition)
        return
    study = Study(config, repetition) if study is None else study
    total, count = 0.0, 0
    while not study.done:
        proposal = study.ask()
        t0 = time.perf_counter()
        traj = simulate_round(config, proposal, repetition)
        t1 = time.perf_counter()
        study.tell(RoundOutcome.from_trajectory(traj))
        t2 = time.perf_counter()
        total += float(traj.returns.sum())
        count += proposal.size
        best_value, best_values = None, None
        if study.Y.size:
            k = int(np.argmax(study.Y))
            best_value, best_values = float(study.Y[k]), study.space.from_unit(study.X[k])
        yield RoundResult(repetition=repetition, proposal=proposal, trajectory=traj, best_value=best_value,
                          best_values=best_values, cumulative_mean_return=total / count,
                          timings={"ask": proposal.ask_seconds, "simulate": t1 - t0, "tell": t2 - t1})


def score_recommendation(config: StudyConfig, rec: Recommendation, repetition: int) -> float:
    """Mean return of the recommended parameters on fresh simulated participants."""
    n = config.optimiser.recommendation_participants
    rng = np.random.default_rng(round_seed(config.seed, repetition, RECOMMENDATION_ROUND, 1))
    traj = run_cohort(config.dynamics, config.schedule.episode_length, rng, prior=rec.prior,
                      beta=np.repeat(rec.beta[None], n, axis=0), noise_sd=np.repeat(rec.noise_sd[None], n, axis=0),
                      probability_nodes=config.policy.probability_nodes)
    return float(traj.returns.mean())


def study_metrics(rounds: list[RoundResult]) -> dict:
    returns = np.concatenate([r.returns for r in rounds])
    disengaged = np.concatenate([r.trajectory.disengaged for r in rounds])
    counts = sum(r.trajectory.action_counts() for r in rounds)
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


def run_study(config: StudyConfig, repetition: int = 0, on_round=None) -> StudyResult:
    """Run one repetition to the end (any method); ``on_round(result)`` is called after every round."""
    from .stepper import SteppedStudy  # the one round-by-round mechanism (it builds on this module)

    run = SteppedStudy(config, repetition)
    while not run.done:
        res = run.step()
        if on_round is not None:
            on_round(res)
    return run.finish()


def finish_study(config: StudyConfig, repetition: int, rounds: list[RoundResult], recommendation: Recommendation | None,
                 recommended_return: float, started: float) -> StudyResult:
    """The :class:`StudyResult` of finished rounds, with their metrics (``started``: ``time.perf_counter()``)."""
    metrics = study_metrics(rounds)
    metrics["recommended_return"] = recommended_return
    return StudyResult(config, repetition, rounds, recommendation, recommended_return, time.perf_counter() - started,
                       metrics)


def _worker_init() -> None:
    import torch

    torch.set_num_threads(1)


def _run_one(args: tuple[str, int]) -> StudyResult:
    config_json, repetition = args
    return run_study(StudyConfig.from_json(config_json), repetition)


def default_workers(repetitions: int) -> int:
    return max(1, min(repetitions, os.cpu_count() or 1))


def map_in_processes(fn, items: list, workers: int | None = None, on_done=None) -> list:
    """``[fn(item) for item in items]`` in worker processes (one torch thread each), in order.

    ``fn`` must be a module-level function; ``workers=1`` (or one item) runs in this process.
    ``on_done(result)`` is called as each item finishes.
    """
    workers = default_workers(len(items)) if workers is None else max(1, int(workers))
    if workers == 1 or len(items) <= 1:
        out = []
        for item in items:
            out.append(fn(item))
            if on_done is not None:
                on_done(out[-1])
        return out
    # fork keeps start-up cheap and works from any __main__
    ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
    results: dict[int, object] = {}
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init) as pool:
        futures = {pool.submit(fn, item): k for k, item in enumerate(items)}
        for fut in as_completed(futures):
            res = fut.result()
            results[futures[fut]] = res
            if on_done is not None:
                on_done(res)
    return [results[k] for k in range(len(items))]


def run_repetitions(config: StudyConfig, repetitions: int | None = None, workers: int | None = None,
                    on_done=None) -> list[StudyResult]:
    """Run repetitions ``0..n-1`` in worker processes (``workers=1`` runs them in this process).

    Results come back ordered by repetition; they do not depend on ``workers``.
    ``on_done(result)`` is called as each repetition finishes.
    """
    n = config.repetitions if repetitions is None else int(repetitions)
    payload = config.to_json()
    return map_in_processes(_run_one, [(payload, r) for r in range(n)], workers, on_done)


def _mean_se(values: list[float]) -> dict:
    arr = np.asarray(values, dtype=float)
    se = float(arr.std(ddof=1) / np.sqrt(arr.size)) if arr.size > 1 else 0.0
    return {"mean": float(arr.mean()), "se": se}


def summarise(config: StudyConfig, results: list[StudyResult], wall_seconds: float | None = None) -> dict:
    """The ``summary.json`` content: means and standard errors over repetitions."""
    avg = [r.metrics["study_average_return"] for r in results]
    per_round = np.array([r.metrics["per_round_mean_return"] for r in results])
    return {
        "name": config.name,
        "method": config.optimiser.method,
        "space": config.policy.space,
        "prior_mode": config.policy.prior_mode,
        "schedule": config.schedule.label,
        "participants": config.schedule.total_participants,
        "reps": len(results),
        "seed": config.seed,
        "study_average_return": {**_mean_se(avg), "per_rep": avg},
        "post_mrt_average_return": _mean_se([r.metrics["post_mrt_average_return"] for r in results]),
        "late_average_return": _mean_se([r.metrics["late_average_return"] for r in results]),
        "final_round_return": _mean_se([r.metrics["final_round_return"] for r in results]),
        "recommended_return": _mean_se([r.recommended_return for r in results]),
        "disengagement_rate": _mean_se([r.metrics["disengagement_rate"] for r in results]),
        "action_mix": np.mean([r.metrics["action_mix"] for r in results], axis=0).tolist(),
        "per_round_mean_return": per_round.mean(axis=0).tolist(),
        "optimal_return": optimal_return(config.dynamics, config.schedule.episode_length),
        "wall_seconds": float(sum(r.wall_seconds for r in results) if wall_seconds is None else wall_seconds),
        "seconds_per_study": float(np.mean([r.wall_seconds for r in results])),
    }
