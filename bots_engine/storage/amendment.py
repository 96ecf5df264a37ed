"""Adopting a new remaining schedule or method between the rounds of a real study - an audited amendment.

After a round is recorded the designer may re-plan (:mod:`bots_engine.calibration.replan`): fit the
data so far, simulate candidate remaining schedules and methods, and pick one. Adopting it is the
only way the plan of a running study changes, and it changes only what is still to come:

* **between rounds only** - every proposed round recorded, the study not complete;
* **the rounds done stay as they happened** - their sizes, data, GP points, prior and trust region;
* **the same participants** - the remaining rounds use exactly the participants left (the budget
  a protocol and an ethics approval name does not change by re-planning);
* **only the schedule, the method and - right after the MRT - the parameter space** - the JITAI
  model, the seed and everything else are the study's; the space may change only before the
  Sobol round (from round 1), while no round has points in it; a method that does not search the
  space (TS(Update)) cannot take over from one that does (or the reverse) after round 1, and
  deep-RL baselines have no ask/tell form;
* **said, and attributed** - a reason in the designer's words, who adopted it, and the evidence
  (e.g. the re-plan's comparison) stored with it.

:func:`adopt` checks all of it and writes one ``amendments`` row with its ``adopt`` audit event
(:meth:`.store.StudyStore.add_amendment`); any refusal is an :class:`AdoptionRefused` (a
:class:`ConfigError`) naming the field and what is allowed, or a :class:`StoreError`, and nothing is
written.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import get_args

from ..config import ConfigError, PolicyConfig, StudyConfig
from ..methods import get_method
from .access import require
from .store import STATUS_RECORDED, Amendment, StoreError, StudyStore

SPACES: tuple[str, ...] = get_args(PolicyConfig.model_fields["space"].annotation)
MAX_REASON = 2000
MAX_EVIDENCE_BYTES = 2_000_000
MAX_ROUNDS_LEFT = 200


class AdoptionRefused(ConfigError):
    """A change :func:`adopt` refuses: ``problems`` name the field and what is allowed; nothing was written."""

    heading = "not adopted (nothing was written to the study)"

    def __init__(self, problems: list[str]):
        super().__init__(problems)
        ValueError.__init__(self, "not adopted:\n  - " + "\n  - ".join(self.problems))


def remaining_config(config: StudyConfig, next_round: int, schedule: Sequence[int], method: str,
                     space: str | None = None, takeover: bool = True) -> StudyConfig:
    """``config`` with the rounds from ``next_round`` on of sizes ``schedule``, run by ``method`` (in ``space``;
    None keeps the study's). ``takeover=False`` skips the rule on which method may take over from which (for a
    simulated reference, never for an adopted plan).

    :class:`ConfigError` naming what does not fit (see the module docstring for the rules).
    """
    sizes = config.schedule.round_sizes
    left = int(sum(sizes[next_round:]))
    problems = []
    schedule = [int(s) for s in schedule]
    if not schedule:
        problems.append("schedule: at least one round must remain")
    elif len(schedule) > MAX_ROUNDS_LEFT or any(not 1 <= s <= 100_000 for s in schedule):
        problems.append(f"schedule {schedule}: 1 to {MAX_ROUNDS_LEFT} rounds of 1 to 100000 participants each")
    elif sum(schedule) != left:
        problems.append(f"schedule {schedule}: uses {sum(schedule)} participants; the study has {left} left (rounds "
                        f"{next_round}.. of {list(sizes)})")
    try:
        spec = get_method(method)
    except ValueError as exc:
        raise ConfigError(problems + [f"method: {exc}"]) from None
    if not spec.real_study:
        problems.append(f"method {method}: a deep-RL baseline has no ask/tell form for a real study")
    if takeover and spec.searches_space != get_method(config.optimiser.method).searches_space and next_round > 1:
        problems.append(f"method {method}: cannot take over from {config.optimiser.method} mid-study (one searches "
                        "the parameter space, the other does not)")
    if space is not None and space != config.policy.space:
        if space not in SPACES:
            problems.append(f"space {space!r}: one of {', '.join(SPACES)}")
        elif next_round > 1:
            problems.append(f"space {space}: the parameter space can change only right after the MRT (from round 1); "
                            f"rounds 1..{next_round - 1} already have points in the {config.policy.space} space")
    if problems:
        raise ConfigError(problems)
    done = list(sizes[:next_round])
    new = done + schedule
    if len(new) < 3:
        raise ConfigError([f"schedule {schedule}: a study has an MRT, a Sobol round and at least one BO round"])
    return config.with_overrides(schedule={"mrt_size": new[0], "sobol_size": new[1], "batch_sizes": tuple(new[2:]),
                                           "budget": None},
                                 optimiser={"method": method}, policy={"space": space or config.policy.space})


def describe_change(old: StudyConfig, new: StudyConfig, from_round: int) -> str:
    """What an amendment changes, in words a protocol amendment can quote."""
    parts = []
    a, b = old.schedule.round_sizes[from_round:], new.schedule.round_sizes[from_round:]
    if list(a) != list(b):
        parts.append(f"the remaining rounds {', '.join(map(str, a))} become {', '.join(map(str, b))}")
    if old.optimiser.method != new.optimiser.method:
        parts.append(f"the method {get_method(old.optimiser.method).label} becomes "
                     f"{get_method(new.optimiser.method).label}")
    if old.policy.space != new.policy.space:
        parts.append(f"the parameter space {old.policy.space} becomes {new.policy.space}")
    return "; ".join(parts)


def _plain(x):
    """JSON data with every non-finite number as null (the store writes strict JSON)."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def adopt(db_path: str | Path, schedule: Sequence[int], method: str | None, reason: str, adopted_by: str,
          evidence: dict | None = None, space: str | None = None) -> Amendment:
    """Adopt a new remaining schedule (and method, space; None keeps the study's) from the next round on.

    Returns the stored :class:`Amendment`; :class:`ConfigError` for a change the rules refuse,
    :class:`StoreError` when the study is not between rounds (or the store refuses writing).
    """
    problems = []
    reason = " ".join(str(reason or "").split())
    adopted_by = " ".join(str(adopted_by or "").split())
    if not reason:
        problems.append("reason: say why the plan changes (a sentence the protocol amendment can quote)")
    elif len(reason) > MAX_REASON:
        problems.append(f"reason: {len(reason)} characters; at most {MAX_REASON}")
    if not adopted_by or len(adopted_by) > 200:
        problems.append("adopted_by: who adopts the change (1 to 200 characters)")
    evidence = _plain(evidence)
    if evidence is not None and len(json.dumps(evidence)) > MAX_EVIDENCE_BYTES:
        problems.append(f"evidence: more than {MAX_EVIDENCE_BYTES:,} bytes of JSON; give the comparison only")
    if problems:
        raise AdoptionRefused(problems)
    with StudyStore.open(db_path) as store:
        store.require_current_schema()
        require(store, "adopt")
        info = store.study()
        rounds = store.rounds()
        if rounds and rounds[-1].status != STATUS_RECORDED:
            raise StoreError(f"{store.path}: round {rounds[-1].round_index} is proposed and awaiting its data; adopt a "
                             "new schedule between rounds (after recording it) - nothing was written")
        nxt = len(rounds)
        if nxt >= info.config.schedule.num_rounds:
            raise StoreError(f"{store.path}: the study is complete; there are no rounds left to re-plan")
        try:
            new = remaining_config(info.config, nxt, schedule, method or info.config.optimiser.method, space)
        except ConfigError as exc:
            raise AdoptionRefused(exc.problems) from None
        change = describe_change(info.config, new, nxt)
        if not change:
            raise AdoptionRefused([f"schedule {list(schedule)}: this is the plan already in force (rounds "
                                   f"{', '.join(map(str, info.config.schedule.round_sizes[nxt:]))} with "
                                   f"{info.config.optimiser.method}, space {info.config.policy.space}); nothing to "
                                   "adopt"])
        return store.add_amendment(new, nxt, change, reason, evidence, adopted_by)
