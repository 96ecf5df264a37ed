"""Simulated participants for the rounds of a BOTS or TS study (docs/method.md §1-6).

* :func:`simulate_round` - the cohort of one proposed round, simulated with the JITAI model;
* :func:`simulated_rounds` - the ask / simulate / tell loop of a :class:`~.core.Study`, one
  :class:`~.results.RoundResult` per round;
* :func:`score_recommendation` - the recommended parameters on fresh simulated participants;
* :func:`final_gp_snapshot` - the GP the recommendation is read from.

Every random draw is seeded from ``(seed, repetition, round, stream)`` (:func:`~.core.round_seed`):
stream 0 the proposal, stream 1 the simulated participants. The deep-RL baselines, which have no
ask/tell form, run through ``bots_engine.baselines.rl_study``; ``bots_engine.simulation`` runs any
method.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch

from ..common import SeedStream
from ..config import StudyConfig
from ..numerics import with_engine_threads
from ..optimisation.gp import GPSnapshot, fit_gp, snapshot
from .core import PHASE_MRT, Recommendation, RoundOutcome, RoundProposal, Study, round_seed
from .episode import CohortTrajectory, run_cohort
from .results import RECOMMENDATION_ROUND, RoundResult


def simulate_round(config: StudyConfig, proposal: RoundProposal, repetition: int) -> CohortTrajectory:
    """Simulated participants for one proposed round."""
    rng = np.random.default_rng(round_seed(config.seed, repetition, proposal.round_index, SeedStream.SIMULATION))
    common: dict[str, Any] = dict(probability_nodes=config.policy.probability_nodes)
    if proposal.phase == PHASE_MRT:
        return run_cohort(config.dynamics, config.schedule.episode_length, rng,
                          action_probabilities=proposal.action_probabilities, num_participants=proposal.size, **common)
    return run_cohort(config.dynamics, config.schedule.episode_length, rng, prior=proposal.prior, beta=proposal.beta,
                      noise_sd=proposal.noise_sd, **common)


def simulated_rounds(study: Study) -> Iterator[RoundResult]:
    """Run ``study`` to its end with simulated participants, yielding each finished round."""
    config, repetition = study.config, study.repetition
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
    rng = np.random.default_rng(round_seed(config.seed, repetition, RECOMMENDATION_ROUND, SeedStream.SIMULATION))
    traj = run_cohort(config.dynamics, config.schedule.episode_length, rng, prior=rec.prior,
                      beta=np.repeat(rec.beta[None], n, axis=0), noise_sd=np.repeat(rec.noise_sd[None], n, axis=0),
                      probability_nodes=config.policy.probability_nodes)
    return float(traj.returns.mean())


@with_engine_threads
def final_gp_snapshot(study: Study) -> GPSnapshot | None:
    """Snapshot of the GP ``study.recommend()`` fits on the study's current data (None when it fits none).

    Fitted with the seed :meth:`Study.recommend` uses at this point, so after the last round it is
    the model the recommendation was read from.
    """
    if study.spec.family == "ts" or study.X.shape[0] == 0 or np.ptp(study.Y) == 0:
        return None
    torch.manual_seed(round_seed(study.config.seed, study.repetition, study.round_index, SeedStream.ASK))
    model = fit_gp(study.X, study.Y, study.config.optimiser.gp, noise_prior=study.gp_noise_prior)
    return snapshot(model, study.X, study.Y)
