"""One simulated study, one round per call - the mechanism behind :func:`runner.run_study` and the dashboard.

    run = SteppedStudy(config)
    while not run.done:
        res = run.step()            # one finished RoundResult (show progress, store it, ...)
    result = run.finish()           # the StudyResult run_study(config) returns - same rounds, same metrics

The rounds come from :func:`runner.iterate_study` (for the deep-RL baselines from
``baselines.rl_study.iterate_rl_study`` with an agent kept here); ``finish`` scores the
recommendation and builds the result with :func:`runner.finish_study`: BOTS and TS methods by
``Study.recommend`` on fresh simulated participants, the deep-RL baselines by their frozen final
agent. A run stopped early still gives its rounds as a :class:`StudyResult` through
:meth:`SteppedStudy.partial_result` (no recommendation; ``recommended_return`` is NaN), which the
CSV tables of :mod:`bots_engine.export.tables` accept.

``wall_seconds`` counts only the time spent inside :meth:`step` and :meth:`finish`, not the time a
caller spends between steps.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from ..config import RL_METHODS, TS_METHODS, StudyConfig
from ..optimisation.gp import GPSnapshot, fit_gp, snapshot
from .core import Study, round_seed
from .runner import RoundResult, StudyResult, finish_study, iterate_study, score_recommendation


class SteppedStudy:
    """A simulated study (one repetition) advanced one round per :meth:`step`."""

    def __init__(self, config: StudyConfig, repetition: int = 0):
        self.config = config
        self.repetition = int(repetition)
        self.rounds: list[RoundResult] = []
        self.seconds = 0.0
        self.study: Study | None = None
        self.agent = None
        self._result: StudyResult | None = None
        if config.optimiser.method in RL_METHODS:
            from ..baselines.rl_study import iterate_rl_study, make_agent

            self.agent = make_agent(config, self.repetition)
            self._rounds = iterate_rl_study(config, self.repetition, self.agent)
        else:
            self.study = Study(config, self.repetition)
            self._rounds = iterate_study(config, self.repetition, self.study)

    @property
    def num_rounds(self) -> int:
        return self.config.schedule.num_rounds

    @property
    def done(self) -> bool:
        return len(self.rounds) >= self.num_rounds

    @property
    def result(self) -> StudyResult | None:
        """The finished study once :meth:`finish` has run, else None."""
        return self._result

    def step(self) -> RoundResult:
        """Run the next round and return it (``RuntimeError`` when every round has run)."""
        if self.done:
            raise RuntimeError(f"all {self.num_rounds} rounds have run; call finish()")
        t0 = time.perf_counter()
        try:
            res = next(self._rounds)
        finally:
            self.seconds += time.perf_counter() - t0
        self.rounds.append(res)
        return res

    def finish(self) -> StudyResult:
        """Score the recommendation and return the :class:`StudyResult` (idempotent)."""
        if self._result is not None:
            return self._result
        if not self.done:
            raise RuntimeError(f"only {len(self.rounds)} of {self.num_rounds} rounds have run")
        started = time.perf_counter() - self.seconds  # wall_seconds = the time spent in step() and finish()
        if self.agent is not None:
            from ..baselines.rl_study import score_agent

            rec, rec_return = None, score_agent(self.config, self.agent, self.repetition)
        else:
            rec = self.study.recommend()
            rec_return = score_recommendation(self.config, rec, self.repetition)
        self._result = finish_study(self.config, self.repetition, list(self.rounds), rec, rec_return, started)
        self.seconds = self._result.wall_seconds
        return self._result

    def partial_result(self) -> StudyResult:
        """The finished result, or the rounds run so far as a StudyResult without recommendation."""
        if self._result is not None:
            return self._result
        if not self.rounds:
            raise RuntimeError("no round has run yet")
        return finish_study(self.config, self.repetition, list(self.rounds), None, float("nan"),
                            time.perf_counter() - self.seconds)

    def final_gp(self) -> GPSnapshot | None:
        """The GP on every evaluated point of the study so far (None without BO data or for TS / deep RL).

        Fitted with the seed :meth:`Study.recommend` uses at this point, so after the last round it is
        the model the recommendation was read from.
        """
        return final_gp_snapshot(self.study) if self.study is not None else None


def final_gp_snapshot(study: Study) -> GPSnapshot | None:
    """Snapshot of the GP ``study.recommend()`` fits on the study's current data (None when it fits none)."""
    if study.config.optimiser.method in TS_METHODS or study.X.shape[0] == 0 or np.ptp(study.Y) == 0:
        return None
    torch.manual_seed(round_seed(study.config.seed, study.repetition, study.round_index, 0))
    model = fit_gp(study.X, study.Y, study.config.optimiser.gp)
    return snapshot(model, study.X, study.Y)
