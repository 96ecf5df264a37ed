"""One simulated study of any method, one round per call - the mechanism behind every simulated run.

    run = SteppedStudy(config)
    while not run.done:
        res = run.step()            # one finished RoundResult (show progress, store it, ...)
    result = run.finish()           # the StudyResult run_study(config) returns - same rounds, same metrics

The method's family (``bots_engine.methods``) decides where the rounds come from: a BOTS, Sobol
or TS study is a :class:`~bots_engine.study.core.Study` run by
:func:`~bots_engine.study.simulated.simulated_rounds`; a deep-RL baseline is an agent run by
:func:`~bots_engine.baselines.rl_study.rl_rounds`. ``finish`` scores the result the same way for
both - the recommendation (BOTS/TS) or the frozen final agent (deep RL) on fresh simulated
participants - and builds the :class:`~bots_engine.study.results.StudyResult`. A run stopped
early still gives its rounds through :meth:`SteppedStudy.partial_result` (no recommendation;
``recommended_return`` is NaN), which the CSV tables of :mod:`bots_engine.export.tables` accept.

``wall_seconds`` counts only the time spent inside :meth:`step` and :meth:`finish`, not the time a
caller spends between steps.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import cast

from ..baselines.rl_study import make_agent, rl_rounds, score_agent
from ..config import StudyConfig
from ..methods import get_method
from ..numerics import with_engine_threads
from ..optimisation.gp import GPSnapshot
from ..study.core import Study
from ..study.results import RoundResult, StudyResult, finish_study
from ..study.simulated import final_gp_snapshot, score_recommendation, simulated_rounds


class SteppedStudy:
    """A simulated study (one repetition) advanced one round per :meth:`step`."""

    def __init__(self, config: StudyConfig, repetition: int = 0):
        self.config = config
        self.repetition = int(repetition)
        self.spec = get_method(config.optimiser.method)
        self.rounds: list[RoundResult] = []
        self.seconds = 0.0
        self.study: Study | None = None
        self.agent = None
        self._result: StudyResult | None = None
        if self.spec.family == "rl":
            self.agent = make_agent(config, self.repetition)
            self._rounds = rl_rounds(config, self.repetition, self.agent)
        else:
            self.study = Study(config, self.repetition)
            self._rounds = simulated_rounds(self.study)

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

    @with_engine_threads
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

    @with_engine_threads
    def finish(self) -> StudyResult:
        """Score the recommendation and return the :class:`StudyResult` (idempotent)."""
        if self._result is not None:
            return self._result
        if not self.done:
            raise RuntimeError(f"only {len(self.rounds)} of {self.num_rounds} rounds have run")
        started = time.perf_counter() - self.seconds  # wall_seconds = the time spent in step() and finish()
        if self.agent is not None:
            rec, rec_return = None, score_agent(self.config, self.agent, self.repetition)
        else:
            rec = cast(Study, self.study).recommend()  # a study without an agent runs a Study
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

        After the last round it is the model the recommendation was read from.
        """
        return final_gp_snapshot(self.study) if self.study is not None else None


def iterate_study(config: StudyConfig, repetition: int = 0) -> Iterator[RoundResult]:
    """The rounds of one simulated study of any method, each yielded as it finishes."""
    run = SteppedStudy(config, repetition)
    while not run.done:
        yield run.step()


def run_study(config: StudyConfig, repetition: int = 0, on_round=None) -> StudyResult:
    """Run one repetition to the end (any method); ``on_round(result)`` is called after every round."""
    run = SteppedStudy(config, repetition)
    while not run.done:
        res = run.step()
        if on_round is not None:
            on_round(res)
    return run.finish()
