"""The life of a real study in its store: create it, propose each round, record each round's data, say where it stands.

    create_study(config, "trial.db")              # once
    next_round("trial.db", "round_files/")        # assignments.csv + prior.json for the phone app
    record("trial.db", "round_0_log.csv")         # after the cohort's episode: the decision log
    status("trial.db")                            # where the study stands, best parameters so far

Shared by the ``bots study`` CLI and the dashboard. A simulated rehearsal of a round is
:mod:`.rehearsal`; the export of all data and a reproducibility bundle is :mod:`.bundle`.

Round protocol: ``next_round`` proposes round ``i`` (``Study.ask`` on the state after round
``i-1``) and stores the proposal before any file is written; calling it again before the round is
recorded rewrites the same files from the stored proposal (nothing is recomputed). ``record``
validates a log against the pending round and ``tell`` s the study **with the stored proposal** -
the parameters the cohort actually ran - then stores the observations, returns and the new state
in one transaction. All randomness is seeded from the config's seed, so a study run through the
store with ``rehearsal.simulate_round`` reproduces a simulated study (``bots_engine.simulation``) exactly.

Re-recording and replacing:

* recording the identical file again (same sha256) is a no-op (status ``unchanged``);
* a different file for an already-recorded round is refused unless ``replace=True``;
* ``replace`` is allowed for the **last recorded round only** (its data are the last input of the
  current study state). The state is rebuilt by replaying that round from the stored state before
  it. If the next round has already been proposed, its proposal is **kept as issued** (its cohort
  may already be running it; it will be told with exactly those parameters) and rounds after it
  are proposed from the replaced data. The replaced file is kept in the store, marked inactive.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np

from ..config import ACTION_NAMES, NUM_ACTIONS, ConfigError, StudyConfig, feature_names, load_config
from ..methods import get_method
from ..optimisation.space import make_space
from ..policy.thompson import GaussianPrior
from ..study.core import PHASE_MRT, RoundProposal, Study
from .access import require
from .files import inside, write_csv, write_text
from .ingest import (
    MAX_FILE_BYTES,
    IngestReport,
    LogError,
    LogSpec,
    error_total,
    first_errors,
    read_table,
    table_participants,
    validate,
)
from .store import (
    SCHEMA_VERSION,
    STATUS_RECORDED,
    Amendment,
    RecordedRound,
    RoundRow,
    StoreError,
    StudyRow,
    StudyStore,
    safe_file_name,
)

ASSIGNMENT_BASE = ["slot", "round", "phase", "policy", "prior_id", *(f"beta_{a}" for a in range(NUM_ACTIONS)),
                   *(f"sigma_{a}" for a in range(NUM_ACTIONS))]
XTS_RULE = ("each day: x = [1, features]; for every action a draw theta_a ~ N(mean_a, cov_a) and compute "
            "u_a = theta_a . x + beta_a; send argmax_a u_a; after observing reward r update only the chosen arm: "
            "cov_a <- sigma_a^2 (x x^T + sigma_a^2 cov_a^-1)^-1, mean_a <- cov_a (x r / sigma_a^2 + cov_a^-1 mean_a) "
            "(beta_a and sigma_a per participant from assignments.csv; each participant starts from this prior)")


@dataclass(frozen=True)
class RoundFiles:
    """What :func:`next_round` wrote: the round, its files and whether it had been proposed before."""

    round_index: int
    phase: str
    slots: range
    assignments: Path
    prior: Path
    reused: bool

    @property
    def paths(self) -> list[Path]:
        return [self.assignments, self.prior]


# ---------------------------------------------------------------------- helpers
def _open(db_path: str | Path, readonly: bool = False) -> StudyStore:
    return StudyStore.open(db_path, readonly=readonly)


def _study_at(store: StudyStore, info: StudyRow, round_index: int) -> Study:
    """The study as it stood before round ``round_index``: resumed from the snapshot after ``round_index - 1``,
    under the configuration round ``round_index`` runs under (an adopted amendment's from its round on)."""
    config = info.config_at(round_index)
    if round_index == 0:
        return Study(config, info.repetition)
    state = store.state_after(round_index - 1)
    if state is None:
        raise StoreError(f"{store.path}: corrupt study store (no state snapshot after round {round_index - 1})")
    study = _resume(store, state, config)
    if study.round_index != round_index:
        raise StoreError(f"{store.path}: corrupt study store (snapshot after round {round_index - 1} is at round "
                         f"{study.round_index})")
    return study


def _resume(store: StudyStore, state: dict, config: StudyConfig | None = None) -> Study:
    """``Study.from_state_dict`` (under ``config`` when given: an amendment adopted after the snapshot), a stored
    config this bots-engine no longer accepts becoming a StoreError."""
    if config is not None:
        state = {**state, "config": config.to_dict()}
    try:
        return Study.from_state_dict(state)
    except ConfigError as exc:
        raise StoreError(f"{store.path}: the stored study state does not validate with this bots-engine: "
                         + "; ".join(exc.problems)) from None


def _next_round_index(store: StudyStore) -> int:
    last = store.last_recorded_round()
    return 0 if last is None else last.round_index + 1



# ---------------------------------------------------------------------- create
def create_study(config: StudyConfig | str | Path, db_path: str | Path, name: str | None = None) -> dict:
    """Create a store for ``config`` (a :class:`StudyConfig` or a TOML path) at ``db_path``; returns :func:`status`.

    A TOML path's original text is kept in the store next to the resolved config. Raises
    :class:`ConfigError` for an invalid config or a deep-RL baseline method (no ask/tell study) and
    :class:`StoreError` when ``db_path`` already exists.
    """
    source = None
    if not isinstance(config, StudyConfig):
        path = Path(config)
        config = load_config(path)  # a clear ConfigError for a folder, a binary, a deep or an empty file
        source = path.read_bytes().decode("utf-8")  # valid UTF-8: it parsed
    if not get_method(config.optimiser.method).real_study:
        problem = (f"optimiser.method: {config.optimiser.method!r} is a simulated deep-RL baseline that learns "
                   "within rounds; a real study runs a BOTS or TS method")
        raise ConfigError([problem])
    with StudyStore.create(db_path, config, name=name, source_toml=source):
        pass
    return status(db_path)


# ---------------------------------------------------------------------- next
def next_round(db_path: str | Path, out_dir: str | Path) -> RoundFiles:
    """Propose the next round (or reuse the pending one) and write ``assignments.csv`` and ``prior.json``.

    ``assignments.csv``: one row per slot of the round - ``slot, round, phase, policy (mrt|xts),
    prior_id, beta_0..beta_3, sigma_0..sigma_3``, the parameter values ``param_<name>`` and, for the
    MRT round, the randomisation ``p_action_0..p_action_3``. ``prior.json``: the round's per-arm prior
    (mean ``(F,)``, covariance ``(F, F)``), sigma, feature names, the MRT randomisation and the xTS
    rule - everything the phone app needs to run the cohort. Raises :class:`StoreError` when the
    study is complete or its audit trail does not verify (nothing is written then).
    """
    out = Path(out_dir)
    with _open(db_path) as store:
        store.require_current_schema()  # an old file is upgraded by `bots study migrate` only, never by a write
        require(store, "propose")
        info = store.study()
        pending = store.pending_round()
        reused = pending is not None
        # the phone app gets these files: never from data someone changed. A new proposal is checked by its
        # write transaction; a stored one is checked here.
        if reused:
            audit = store.verify(full=True)
            if not audit.ok:
                raise StoreError(f"{store.path}: the store's audit trail does not verify ({audit.problems[0]}); "
                                 "nothing was written (no assignments) - run `bots study verify` and restore the "
                                 "file from a backup")
        else:
            if not store.integrity.ok:  # refused before the minutes an acquisition may take (the write would refuse)
                raise StoreError(f"{store.path}: the store's audit trail does not verify ({store.integrity.problems[0]}); "
                                 "nothing was written - run `bots study verify` and restore the file from a backup")
            i = _next_round_index(store)
            study = _study_at(store, info, i)
            if study.done:
                raise StoreError(f"{store.path}: the study is complete ({i} rounds recorded); nothing to propose")
            pending = store.add_proposal(study.ask(), info.config)
        pending = cast(RoundRow, pending)  # the stored pending round, or the one just added
        proposal = store.proposal(pending.round_index)
        out.mkdir(parents=True, exist_ok=True)
        a = write_csv(inside(out, "assignments.csv"), *assignment_table(store, info, pending.round_index))
        p = write_text(inside(out, "prior.json"), json.dumps(_prior_document(info, proposal, pending), indent=2))
    return RoundFiles(pending.round_index, pending.phase, pending.slots, a, p, reused)


def assignment_table(store: StudyStore, info: StudyRow, round_index: int | None = None) -> tuple[list, list]:
    """Header and rows of ``assignments.csv``: one row per slot of round ``round_index`` (every round when None)."""
    names = list(make_space(info.config.policy).names)
    header = ASSIGNMENT_BASE + [f"param_{n}" for n in names] + [f"p_action_{a}" for a in range(NUM_ACTIONS)]
    where, params = ("WHERE round_index = ?", (round_index,)) if round_index is not None else ("", ())
    cols = ", ".join(["slot", "round_index", "phase", "prior_id"] + ASSIGNMENT_BASE[5:] + ["values_json"])
    probs = _mrt_probabilities(info.config)
    rows = []
    for r in store.query(f"SELECT {cols} FROM assignments {where} ORDER BY slot", params):
        slot, rnd, phase, pid, *numbers, values_json = r
        values = json.loads(values_json) if values_json else {}
        policy = "mrt" if phase == PHASE_MRT else "xts"
        p = list(probs) if phase == PHASE_MRT else [None] * NUM_ACTIONS
        rows.append([slot, rnd, phase, policy, pid, *numbers, *(values.get(n) for n in names), *p])
    return header, rows


def _mrt_probabilities(config: StudyConfig) -> list[float]:
    probs = config.policy.mrt_action_probabilities
    return [1.0 / NUM_ACTIONS] * NUM_ACTIONS if probs is None else [float(p) for p in probs]


def _prior_document(info: StudyRow, proposal: RoundProposal, row: RoundRow) -> dict:
    start, end = info.config.schedule.round_dates(proposal.round_index)
    mrt = proposal.phase == PHASE_MRT
    arms = []
    prior = cast(GaussianPrior, proposal.prior)  # the rounds of a real study have their prior
    for a in range(NUM_ACTIONS):
        sigma = np.unique(proposal.noise_sd[:, a])
        arms.append({"action": a, "name": ACTION_NAMES[a], "mean": prior.mean[a].tolist(),
                     "cov": prior.cov[a].tolist(),
                     "sigma": float(sigma[0]) if sigma.size == 1 else None})
    return {
        "format": "bots-prior/1", "study": info.name, "seed": info.seed, "round": proposal.round_index,
        "phase": proposal.phase, "policy": "mrt" if mrt else "xts", "prior_id": row.prior_id,
        "slots": [row.first_slot, row.first_slot + row.size - 1], "episode_length": info.config.schedule.episode_length,
        "planned_cohort_start": start.isoformat(), "planned_cohort_end": end.isoformat(),
        "feature_names": ["intercept", *feature_names(info.config)],
        "arms": arms,
        "sigma_note": "sigma is per participant: see sigma_0..sigma_3 in assignments.csv"
        if any(arm["sigma"] is None for arm in arms) else "sigma is the same for every participant of the round",
        "randomisation_probabilities": cast(np.ndarray, proposal.action_probabilities).tolist() if mrt else None,
        "rule": ("draw each day's action at random with randomisation_probabilities" if mrt else XTS_RULE),
        "decision_log_columns": ["participant", "day", *feature_names(info.config), "action", "probability",
                                 "reward", "disengaged"],
    }


# ---------------------------------------------------------------------- record
def _read_source(log: str | Path | bytes, source_name: str | None) -> tuple[bytes, str]:
    if isinstance(log, (bytes, bytearray)):
        return bytes(log), source_name or "upload.csv"
    path = Path(log)
    if not path.is_file():
        raise StoreError(f"{path}: no such decision-log file")
    size = path.stat().st_size
    if size > MAX_FILE_BYTES:
        raise StoreError(f"{path}: file is {size:,} bytes; the limit for a decision log is {MAX_FILE_BYTES:,}")
    return path.read_bytes(), source_name or path.name


def _rejected(errors: list[LogError], message: str, name: str, sha: str, round_index: int | None = None,
              error_count: int | None = None, warnings: list[str] | None = None) -> IngestReport:
    return IngestReport("rejected", round_index=round_index, errors=errors,
                        error_count=len(errors) if error_count is None else error_count, warnings=warnings or [],
                        message=message, source_name=name, sha256=sha)


def _round_of_slots(config: StudyConfig, slots: np.ndarray) -> np.ndarray:
    """Round index of each slot under the schedule (``num_rounds`` for slots beyond the budget)."""
    ends = np.cumsum(config.schedule.round_sizes)
    return np.searchsorted(ends, slots, side="right")


def _target_round(store: StudyStore, config: StudyConfig, participants: np.ndarray) -> RoundRow | None:
    """The stored round most of the log's participants belong to, else the pending round."""
    rounds = {r.round_index: r for r in store.rounds()}
    if participants.size:
        idx, counts = np.unique(_round_of_slots(config, participants), return_counts=True)
        for k in np.argsort(-counts, kind="stable"):
            if int(idx[k]) in rounds:
                return rounds[int(idx[k])]
    return store.pending_round()


def _refusal(store: StudyStore, target: RoundRow | None, replace: bool) -> str | None:
    """Why a log for ``target`` may not be recorded now (None when it may)."""
    if target is None:
        nxt = _next_round_index(store)
        return (f"no round is awaiting data: propose round {nxt} first with `bots study next` (the log's "
                "participants are not slots of any proposed round)")
    if target.status != STATUS_RECORDED:
        return None
    src = store.active_source(target.round_index)
    src_text = f"{src.file_name!r} (sha256 {src.sha256[:12]}..., recorded {src.recorded})" if src else "a log"
    if not replace:
        return (f"round {target.round_index} is already recorded from {src_text}; this file is different. To "
                f"replace round {target.round_index}'s data, record it again with replacing on (`bots study record "
                "--replace --reason TEXT`; on the dashboard's Run a study page, tick \"Replace the last recorded round\" "
                "and give the reason); only the "
                "last recorded round can be replaced")
    last = store.last_recorded_round()
    if last is not None and last.round_index != target.round_index:
        return (f"round {target.round_index} cannot be replaced: only the last recorded round (round "
                f"{last.round_index}) can be, because later rounds were computed from its data")
    return None


MAX_REASON = 500  # characters of a replace's reason


def replace_reason_problem(reason: str | None) -> str | None:
    """Why ``reason`` cannot be a replace's reason (None: it can): it is required, plain text, at most 500 characters."""
    text = (reason or "").strip()
    if not text:
        return ("a replace needs a reason, in words the audit trail can keep (`bots study record --replace --reason "
                "TEXT`; on the dashboard, the reason field beside \"Replace the last recorded round\")")
    if len(text) > MAX_REASON or any(ord(ch) < 32 for ch in text):
        return f"the reason must be one line of plain text of at most {MAX_REASON} characters"
    return None


def record(db_path: str | Path, log: str | Path | bytes, replace: bool = False, allow_missing: bool = False,
           source_name: str | None = None, check_only: bool = False, reason: str | None = None) -> IngestReport:
    """Validate a decision log and record it as the data of its round; one transaction.

    Replacing a recorded round's data needs a ``reason`` (:func:`replace_reason_problem`); the
    ``replace`` event of the audit trail keeps it.

    ``check_only``: validate it exactly as recording would - every error, and every warning (the
    days a participant did not log, participants without rows) - and write nothing (status
    ``checked``), so a coordinator sees them before the round's data are recorded.

    ``log`` is a CSV path or the file's bytes (then ``source_name`` names it, e.g. an upload's
    name; it is reduced to a safe base name). Rules: see :mod:`.ingest` (validation) and this
    module's docstring (re-recording, ``replace``). Returns an :class:`IngestReport`; a rejected
    log writes nothing. Raises :class:`StoreError` for a missing or unusable store or log file.
    """
    data, raw_name = _read_source(log, source_name)
    name = safe_file_name(raw_name)
    sha = hashlib.sha256(data).hexdigest()
    with _open(db_path) as store:
        store.require_current_schema()
        require(store, "replace" if replace else "record")
        info = store.study()
        same = next((s for s in store.sources(active_only=True) if s.sha256 == sha), None)
        if same is not None:
            n = store.query("SELECT COUNT(*) FROM returns WHERE source_id = ?", (same.source_id,))[0][0]
            return IngestReport("unchanged", round_index=same.round_index, rows=same.rows, participants=n,
                                source_name=name,
                                sha256=sha, message=f"this file (sha256 {sha[:12]}...) is already recorded as round "
                                                    f"{same.round_index}'s data ({same.file_name!r}); nothing changed")
        spec = LogSpec.from_config(info.config)
        table, errors, warnings = read_table(data, spec)
        if table is None:
            return _rejected(errors, f"{name}: not a usable decision log", name, sha, warnings=warnings)
        target = _target_round(store, info.config, table_participants(table))
        refusal = _refusal(store, target, replace)
        if refusal is not None:
            return _recorded_meanwhile(store, sha, name) or _rejected(
                [LogError(None, None, refusal)], refusal, name, sha, None if target is None else target.round_index)
        target = cast(RoundRow, target)  # _refusal refuses a log without a target round
        why = replace_reason_problem(reason) if target.status == STATUS_RECORDED and not check_only else None
        if why is not None:
            return _rejected([LogError(None, None, why)], f"round {target.round_index} was not replaced: {why}", name,
                             sha, target.round_index)
        try:
            return _record_validated(store, info, target, table, errors, warnings, data, name, sha, allow_missing,
                                     check_only, (reason or "").strip())
        except StoreError:
            found = _recorded_meanwhile(store, sha, name)
            if found is None:
                raise
            return found


def _recorded_meanwhile(store: StudyStore, sha: str, name: str) -> IngestReport | None:
    """The report for a file another program recorded while this one was checking it (None if it did not)."""
    same = next((s for s in store.sources(active_only=True) if s.sha256 == sha), None)
    if same is None:
        return None
    return IngestReport("unchanged", round_index=same.round_index, rows=same.rows, source_name=name, sha256=sha,
                        message=f"this file (sha256 {sha[:12]}...) is recorded as round {same.round_index}'s data - "
                                "by another program at the same time; nothing more changed")


def _record_validated(store: StudyStore, info: StudyRow, target: RoundRow, table, structure_errors: list[LogError],
                      warnings: list[str], data: bytes, name: str, sha: str, allow_missing: bool,
                      check_only: bool = False, reason: str = "") -> IngestReport:
    spec = LogSpec.from_config(info.config)
    i = target.round_index
    log, errors, more = validate(table, spec, target.slots, allow_missing, round_label=f"round {i}",
                                 assigned=store.proposal(i).action_probabilities)
    total = error_total(structure_errors) + error_total(errors)
    errors = first_errors(structure_errors + errors, total)
    if errors or log is None:
        return _rejected(errors, f"{name}: {total:,} problem(s); nothing was recorded", name, sha, i,
                         error_count=total, warnings=warnings)
    replacing = target.status == STATUS_RECORDED
    if check_only:
        n = int(np.unique(log.slot).size)
        return IngestReport("checked", round_index=i, rows=log.num_rows, participants=n, warnings=warnings + more,
                            source_name=name, sha256=sha,
                            message=f"{name}: {log.num_rows:,} rows of {n} participants are a valid log of round {i}"
                                    f"{' (it would replace the recorded data)' if replacing else ''}"
                                    f"{'; see the warnings below' if warnings + more else ''}; nothing was recorded yet")
    study = _study_at(store, info, i)
    outcome = log.outcome(target.slots, spec.episode_length)
    try:
        study.tell(outcome, proposal=store.proposal(i))  # the parameters the cohort actually ran, never a recomputation
        store.record_round(_recorded_round(i, target, log, outcome.returns, study.state_dict(), data, name, sha),
                           replace=replacing, reason=reason)
    except ValueError as exc:  # numbers the study cannot use (e.g. returns that overflow); nothing was written
        return _rejected([LogError(None, None, str(exc))], f"{name}: {exc}; nothing was recorded", name, sha, i,
                         warnings=warnings)
    report = IngestReport("replaced" if replacing else "recorded", round_index=i, rows=log.num_rows,
                          participants=int(np.unique(log.slot).size), warnings=warnings + more, source_name=name,
                          sha256=sha, mean_return=float(outcome.returns.mean()))
    report.message = _recorded_message(store, report, target)
    return report


def _recorded_round(i: int, target: RoundRow, log, returns: np.ndarray, state: dict, data: bytes, name: str,
                    sha: str) -> RecordedRound:
    probs = [None if np.isnan(p) else p for p in log.probability.tolist()]
    # a JSON array per row; the floats are validated finite, so repr is exactly what json.dumps writes
    obs = ["[" + ",".join(map(repr, row)) + "]" for row in log.obs.tolist()]
    observations = list(zip(log.slot.tolist(), log.day.tolist(), obs, log.action.tolist(), probs,
                            log.reward.tolist(), log.disengaged.astype(int).tolist(), log.line.tolist()))
    days = log.days_logged(target.slots)
    gone = log.disengaged_participants(target.slots)
    ret_rows = [(slot, float(returns[b]), int(days[b]), int(gone[b])) for b, slot in enumerate(target.slots)]
    return RecordedRound(i, name, sha, data, observations, ret_rows, state)


def _recorded_message(store: StudyStore, report: IngestReport, target: RoundRow) -> str:
    verb = "replaced the data of" if report.status == "replaced" else "recorded"
    text = (f"{verb} round {target.round_index} ({target.phase}): {report.rows:,} rows from "
            f"{report.participants} participant(s), mean return {report.mean_return:.1f}")
    pending = store.pending_round()
    if report.status == "replaced" and pending is not None:
        text += (f"; round {pending.round_index} was already proposed from the earlier data and is kept as issued "
                 "(later rounds use the replaced data)")
    return text


# ---------------------------------------------------------------------- status
def status(db_path: str | Path) -> dict:
    """Where the study stands.

    Keys: ``name, db, seed, method, space, schedule, rounds_total, rounds_recorded, rounds`` (one
    dict per proposed round), ``participants_used, participants_budget, pending_round, complete,
    best`` (``Study.recommend()``: parameter ``values``, the methods' ``gp_mean`` and ``gp_sd``, and
    ``interval``: the honest 95% interval of the mean return there, ``Study.recommendation_interval``;
    None before any BO data), ``best_observed`` (highest single return), ``next_step`` (words),
    ``verified`` (the audit trail checked in full: True / False), ``audit`` (what the check found, in
    words), ``head`` (the chain's head ``<events>:<hash>``, to keep outside the file), ``events`` (who did
    what: :meth:`.store.StudyStore.events`), ``recovered``
    (opening it rolled back an interrupted write) and ``amendments`` (the adopted changes of the
    remaining rounds, :func:`amendment_summary`; ``method`` and ``schedule`` are the ones in force) and
    ``members`` (``person, name, role`` each; empty for a study from before roles).
    """
    with _open(db_path, readonly=True) as store:
        require(store, "read")
        info = store.study()
        audit = store.verify(full=True)
        head = store.head()
        events = store.events()
        members = store.member_rows()
        recovered = store.recovered
        version = store.version
        with store.reading("its rounds"):
            rounds = _round_summaries(store)
            state = store.latest_state()
            pending = store.pending_round()
            best_observed = _best_observed(store)
            study = _resume(store, state, info.config) if state is not None else Study(info.config, info.repetition)
    cfg = info.config
    return {
        "name": info.name, "db": str(db_path), "seed": info.seed, "method": cfg.optimiser.method,
        "space": cfg.policy.space, "schedule": cfg.schedule.label, "rounds_total": cfg.schedule.num_rounds,
        "rounds_recorded": sum(r["status"] == STATUS_RECORDED for r in rounds), "rounds": rounds,
        "participants_used": study.participants_used, "participants_budget": cfg.schedule.total_participants,
        "pending_round": None if pending is None else pending.round_index, "complete": study.done,
        "best": _best(study), "best_observed": best_observed,
        "next_step": (f"upgrade the study file first with `bots study migrate --db {db_path}` (it is at store schema "
                      f"version {version}, the current one is {SCHEMA_VERSION}; no command writes to it until then)"
                      if version < SCHEMA_VERSION else _next_step(db_path, study, pending)),
        "verified": audit.ok, "audit": audit.summary, "head": head, "events": events, "recovered": recovered,
        "amendments": [amendment_summary(a) for a in info.amendments],
        "members": members,
    }


def amendment_summary(a: Amendment) -> dict:
    """An adopted amendment in ``status``'s words: id, from round, what changed, why, who, when."""
    return {"id": a.amendment_id, "from_round": a.from_round, "change": a.change, "reason": a.reason,
            "adopted_by": a.adopted_by, "adopted": a.created, "schedule": a.config.schedule.label,
            "method": a.config.optimiser.method}


def audit_head(db_path: str | Path) -> str | None:
    """The study file's audit head ``<events>:<hash>`` alone (what every write prints; no other check is run)."""
    with _open(db_path, readonly=True) as store:
        require(store, "read")
        return store.head()


def verify(db_path: str | Path, against: str | None = None) -> dict:
    """The whole audit trail checked: ``{"ok", "events", "summary", "problems", "head"}`` (the first broken link first).

    See :func:`.audit.verify` for what is checked - and for what no check of the file alone can
    find: a rewrite of the whole file with recomputed hashes, or a consistent truncation of the tail
    (the last events removed with exactly the rows they wrote), leaves a valid-looking store.
    ``against``: an earlier head of this file kept elsewhere (``<events>:<hash>``, :func:`.audit.head`;
    printed after every write, in the export manifest, in ``$BOTS_AUDIT_HEAD_LOG``) - the file must
    extend it, which catches both. A malformed anchor is a ValueError naming the form.
    """
    from . import audit as audit_module

    if against is not None:
        audit_module.parse_anchor(against)  # the form first: a typo is not a verdict on the file
    with _open(db_path, readonly=True) as store:
        require(store, "read")
        report = store.verify(full=True)
        head = store.head()
        anchored = [] if against is None else audit_module.check_anchor(store.conn, against)
    problems = list(report.problems) + anchored
    ok = report.ok and not anchored
    if ok:
        summary = report.summary + (f"; it extends the anchor {against.strip()[:24]}..." if against else "")
    else:
        summary = "NOT verified: " + problems[0]
    return {"ok": ok, "events": report.events, "summary": summary, "problems": problems, "head": head}


def _round_summaries(store: StudyStore) -> list[dict]:
    means = dict(store.query("SELECT round_index, AVG(return_value) FROM returns GROUP BY round_index"))
    sources = {s.round_index: s for s in store.sources(active_only=True)}
    out = []
    for r in store.rounds():
        src = sources.get(r.round_index)
        out.append({"round": r.round_index, "phase": r.phase, "size": r.size,
                    "slots": [r.first_slot, r.first_slot + r.size - 1], "status": r.status, "proposed": r.created,
                    "recorded": r.recorded, "mean_return": means.get(r.round_index),
                    "source": None if src is None else src.file_name})
    return out


def _best(study: Study) -> dict | None:
    if study.X.shape[0] == 0:
        return None
    rec = study.recommend()
    interval = study.recommendation_interval(rec)
    names = list(study.space.names)
    return {"values": dict(zip(names, map(float, rec.values))), "beta": rec.beta.tolist(),
            "sigma": rec.noise_sd.tolist(), "gp_mean": rec.gp_mean, "gp_sd": rec.gp_sd,
            "interval": None if interval is None else interval.to_dict()}


def _best_observed(store: StudyStore) -> dict | None:
    """The participant with the highest return among BO/Sobol/TS rounds (round > 0)."""
    rows = store.query("SELECT r.slot, r.round_index, r.return_value, a.values_json FROM returns r "
                       "JOIN assignments a USING (slot) WHERE r.round_index > 0 ORDER BY r.return_value DESC, r.slot "
                       "LIMIT 1")
    if not rows:
        return None
    slot, rnd, value, values_json = rows[0]
    return {"slot": slot, "round": rnd, "return": value, "values": json.loads(values_json) if values_json else None}


def _next_step(db_path: str | Path, study: Study, pending: RoundRow | None) -> str:
    db = str(db_path)
    if pending is not None:
        return (f"round {pending.round_index} ({pending.phase}) is running with participants "
                f"{pending.first_slot}..{pending.first_slot + pending.size - 1}: when their episodes end, record "
                f"the decision log with `bots study record --db {db} LOG.csv` (or stand in simulated participants "
                f"with `bots study simulate-round --db {db}`)")
    if study.done:
        return f"the study is complete: export its data with `bots study export --db {db} --out DIR`"
    return (f"propose round {study.round_index} ({study.phase_of(study.round_index)}, "
            f"{study.config.schedule.round_sizes[study.round_index]} participants) with "
            f"`bots study next --db {db} --out DIR`")


