"""Re-plan a real study between rounds: its remaining participants, simulated in the worlds its data allow.

A study store holds the rounds recorded so far and the study's state after the last of them. For
each candidate - a remaining schedule (the sizes of the rounds still to come, using exactly the
participants left) and a method - the study is resumed from that state with the candidate's
schedule and method (the recorded rounds kept as they happened: their data, GP points, prior and
trust region), and its remaining rounds are simulated in each world (the fitted world and its
draws, :meth:`.fit.Fit.draws`). The outcome of a candidate is the mean return of the remaining
participants, and its gain over TS(Update) run on the same remaining schedule in the same world
with the same random numbers; across the worlds, the mean and the 2.5-97.5% range say how sure the
comparison is. Nothing is written to the store.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import ConfigError, DynamicsConfig, StudyConfig
from ..methods import get_method
from ..storage.amendment import SPACES, remaining_config
from ..storage.store import StoreError, StudyStore
from ..study.core import Study
from ..study.simulated import simulated_rounds

REFERENCE = "ts-update"


@dataclass(frozen=True)
class Candidate:
    """A remaining schedule (sizes of the rounds still to come), a method and a parameter space (None: the study's)."""

    schedule: tuple[int, ...]
    method: str
    space: str | None = None

    @property
    def label(self) -> str:
        where = f", space {self.space}" if self.space else ""
        return f"{get_method(self.method).label}, rounds of {', '.join(map(str, self.schedule))}{where}"


@dataclass
class StudyPoint:
    """Where a study stands: its config, the state after its last recorded round, the rounds and participants left."""

    config: StudyConfig
    state: dict
    next_round: int
    participants_left: int
    rounds_left: int


def study_point(db_path: str | Path) -> StudyPoint:
    """The study's state between rounds; :class:`StoreError` when a round is pending or none is recorded."""
    with StudyStore.open(db_path, readonly=True) as store:
        info = store.study()
        if store.pending_round() is not None:
            raise StoreError(f"{Path(db_path).name}: a round is proposed and awaiting its data; re-plan between rounds "
                             "(record or replace its data first)")
        last = store.last_recorded_round()
        if last is None:
            raise StoreError(f"{Path(db_path).name}: no round is recorded yet; fit the MRT after recording it")
        state = store.state_after(last.round_index)
        if state is None:
            raise StoreError(f"{Path(db_path).name}: no state snapshot after round {last.round_index}")
        sizes = info.config.schedule.round_sizes
        nxt = last.round_index + 1
        return StudyPoint(info.config, json.loads(json.dumps(state)), nxt, int(sum(sizes[nxt:])), len(sizes) - nxt)


def candidate_config(point: StudyPoint, cand: Candidate) -> StudyConfig:
    """The study's config with ``cand``'s remaining schedule and method; ConfigError naming what does not fit
    (the rules of an adopted amendment, :func:`..storage.amendment.remaining_config`)."""
    return remaining_config(point.config, point.next_round, cand.schedule, cand.method, cand.space)


def continue_in(point: StudyPoint, config: StudyConfig, world: DynamicsConfig, repetition: int) -> float:
    """The mean return of the remaining participants when the study goes on under ``config`` in ``world``."""
    state = dict(point.state)
    state["config"] = config.with_overrides(dynamics=world.model_dump()).to_dict()
    state["repetition"] = int(repetition)
    study = Study.from_state_dict(state)
    returns = [r.trajectory.returns for r in simulated_rounds(study)]
    return float(np.mean(np.concatenate(returns))) if returns else float("nan")


@dataclass
class CandidateResult:
    candidate: Candidate
    returns: np.ndarray  # (W,) mean return of the remaining participants in each world
    gains: np.ndarray  # (W,) over TS(Update) on the same schedule, same world and random numbers

    def to_dict(self) -> dict:
        def band(x: np.ndarray) -> dict:
            lo, hi = np.quantile(x, [0.025, 0.975]) if x.size > 1 else (x[0], x[0])
            return {"mean": float(x.mean()), "lo95": float(lo), "hi95": float(hi),
                    "se": float(x.std(ddof=1) / np.sqrt(x.size)) if x.size > 1 else None}  # one world: no se

        return {"schedule": list(self.candidate.schedule), "method": self.candidate.method,
                "space": self.candidate.space, "label": self.candidate.label, "remaining_return": band(self.returns),
                "gain_over_ts_update": band(self.gains), "worlds": int(self.returns.size)}


def replan(point: StudyPoint, candidates: list[Candidate], worlds: list[DynamicsConfig],
           on_progress=None) -> list[CandidateResult]:
    """Every candidate in every world (world ``w`` uses repetition ``w``: common random numbers across candidates)."""
    configs = [candidate_config(point, c) for c in candidates]
    refs: dict[tuple[int, ...], list[float]] = {}
    total = len(worlds) * (len(candidates) + len({c.schedule for c in candidates}))
    done = 0
    out = []
    for cand, cfg in zip(candidates, configs):
        if cand.schedule not in refs:
            # the reference: TS(Update) from here on, whatever ran so far (a simulated comparison, not a plan to adopt)
            ref_cfg = remaining_config(point.config, point.next_round, cand.schedule, REFERENCE, takeover=False)
            refs[cand.schedule] = []
            for w, world in enumerate(worlds):
                refs[cand.schedule].append(continue_in(point, ref_cfg, world, w))
                done += 1
                if on_progress:
                    on_progress(done / total)
        vals = []
        for w, world in enumerate(worlds):
            vals.append(continue_in(point, cfg, world, w))
            done += 1
            if on_progress:
                on_progress(done / total)
        r = np.array(vals)
        out.append(CandidateResult(cand, r, r - np.array(refs[cand.schedule])))
    return out


def parse_candidates(schedules: list[str], methods: list[str], spaces: list[str] | None = None) -> list[Candidate]:
    """``["10,10,10", "15,15"]`` x methods x spaces (None or empty: the study's): every combination."""
    out: list[Candidate] = []
    problems = []
    chosen: list[str | None] = [s for s in (spaces or []) if s] or [None]
    bad = [s for s in chosen if s is not None and s not in SPACES]
    if bad:
        problems.append(f"--spaces: {', '.join(map(repr, bad))} - each one of {', '.join(SPACES)}")
    for text in schedules:
        try:
            sizes = tuple(int(x) for x in text.split(",") if x.strip())
        except ValueError:
            problems.append(f"--schedules {text!r}: give the remaining rounds' sizes, e.g. 10,10,10")
            continue
        if not sizes or any(not 1 <= s <= 100_000 for s in sizes):
            problems.append(f"--schedules {text!r}: each round has 1 to 100000 participants")
            continue
        for m in methods:
            try:
                get_method(m)
            except ValueError as exc:
                problems.append(f"--methods: {exc}")
                continue
            out.extend(Candidate(sizes, m, sp) for sp in chosen)
    if problems:
        raise ConfigError(sorted(set(problems)))
    return out
