"""A decision log as the fit reads it: one row per participant, one column per day of the episode.

A log is read with the same parser and rules as a study's rounds (``storage.ingest``: bounds,
exact numbers, one message per bad cell naming its CSV line and column), but it needs only
``participant, day, C, action, reward`` (the true context ``C``: the fit needs it to say whether a
tailored message was correct) and reads ``disengaged`` and ``probability`` when present, and the
sensed context - ``P`` (the probability of context 1) or ``L`` (the inferred context) - which
informs the context noise. Every
other column - ``H`` and ``D`` among them - is ignored: habituation and disengagement are latent,
reconstructed from the logged actions (:mod:`.model`), never read.

Participants may have any non-negative numbers; days may be missing (a day without a row is taken
as a day without a message, and said in a warning); the day of disengagement (``disengaged = 1``) is
the day the participant left (its reward is not a step count and is not fitted). Shapes: ``N``
participants, ``T`` = the episode length.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..config import ConfigError, StudyConfig
from ..storage.ingest import MAX_FILE_BYTES, LogSpec, read_table, table_participants, validate

CONTEXT = "C"
SENSED = ("P", "L")  # the sensed context, read when logged: the probability of context 1 and the inferred context
MIN_PARTICIPANTS = 4
MIN_DAYS = 40  # logged days with a step count, in all


class LogInputError(ConfigError):
    """A log the fit cannot use; ``problems`` names each line and column (or what is missing)."""

    heading = "unusable decision log"


@dataclass(frozen=True)
class PanelLog:
    """A decision log as ``(N, T)`` arrays.

    ``action`` is -1 on a day without a row; ``reward`` NaN there and on the day of disengagement;
    ``context`` the true context (0/1; -1 without a row); ``left`` ``(N,)`` the day a participant
    disengaged (-1: never, in the log); ``last`` ``(N,)`` its last logged day; ``probability`` the
    logged probability of the action (NaN where not given). ``source`` describes the data
    (a file name and its SHA-256, or a study and its rounds).
    """

    participants: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    context: np.ndarray
    left: np.ndarray
    last: np.ndarray
    probability: np.ndarray
    source: dict
    sensed: np.ndarray | None = None  # (N, T) the logged P (probability of context 1), NaN where not logged
    inferred: np.ndarray | None = None  # (N, T) the logged L (inferred context), -1 where not logged

    @property
    def n(self) -> int:
        return int(self.action.shape[0])

    @property
    def days(self) -> int:
        return int(self.action.shape[1])

    @property
    def logged(self) -> np.ndarray:
        """``(N, T)`` a row exists."""
        return self.action >= 0

    @property
    def observed(self) -> np.ndarray:
        """``(N, T)`` a step count was logged (a row, not the day of disengagement)."""
        return ~np.isnan(self.reward)

    @property
    def num_rows(self) -> int:
        return int(self.logged.sum())

    def with_source(self, **extra) -> PanelLog:
        return replace(self, source={**self.source, **extra})


def panel_from_rows(participant: np.ndarray, day: np.ndarray, context: np.ndarray, action: np.ndarray,
                    reward: np.ndarray, disengaged: np.ndarray, probability: np.ndarray, episode_length: int,
                    source: dict, sensed: np.ndarray | None = None, inferred: np.ndarray | None = None) -> PanelLog:
    """The ``(N, T)`` panel of rows given as arrays of length ``n`` (checked already: see :func:`read_log`);
    ``sensed`` and ``inferred`` the rows' logged ``P`` and ``L``, if the log has them."""
    ids, row = np.unique(np.asarray(participant, dtype=np.int64), return_inverse=True)
    n, t = ids.size, int(episode_length)
    act = np.full((n, t), -1, dtype=np.int64)
    rew = np.full((n, t), np.nan)
    ctx = np.full((n, t), -1, dtype=np.int64)
    prob = np.full((n, t), np.nan)
    day = np.asarray(day, dtype=np.int64)
    act[row, day] = np.asarray(action, dtype=np.int64)
    ctx[row, day] = np.asarray(context, dtype=np.int64)
    prob[row, day] = np.asarray(probability, dtype=float)
    gone = np.asarray(disengaged, dtype=bool)
    rew[row[~gone], day[~gone]] = np.asarray(reward, dtype=float)[~gone]
    left = np.full(n, -1, dtype=np.int64)
    left[row[gone]] = day[gone]
    last = np.full(n, -1, dtype=np.int64)
    np.maximum.at(last, row, day)
    p_sensed = l_inferred = None
    if sensed is not None:
        p_sensed = np.full((n, t), np.nan)
        p_sensed[row, day] = np.asarray(sensed, dtype=float)
    if inferred is not None:
        l_inferred = np.full((n, t), -1, dtype=np.int64)
        l_inferred[row, day] = np.asarray(inferred, dtype=np.int64)
    return PanelLog(ids, act, rew, ctx, left, last, prob, dict(source), p_sensed, l_inferred)


def check_enough(panel: PanelLog) -> None:
    """:class:`LogInputError` saying what is needed when the log is too small to fit."""
    days = int(panel.observed.sum())
    if panel.n < MIN_PARTICIPANTS or days < MIN_DAYS:
        raise LogInputError([f"the log is too small to fit: it has {panel.n} participant(s) and {days} logged day(s) "
                             f"with a step count; the fit needs at least {MIN_PARTICIPANTS} participants and "
                             f"{MIN_DAYS} such days (an MRT of 10 participants over 4 weeks is a small start)"])


def read_log(data: bytes, config: StudyConfig, name: str = "log.csv") -> tuple[PanelLog, list[str]]:
    """The panel of a decision-log CSV and the reader's warnings; :class:`LogInputError` for an unusable log.

    Columns ``participant, day, C, action, reward`` are required, ``probability`` and
    ``disengaged`` optional; days are ``0 .. episode_length - 1`` of ``config``; ``C`` is 0 or 1 and
    a reward is a step count (``>= 0``). A problem names its CSV line and column, as ingestion does.
    """
    spec = LogSpec((CONTEXT,), config.schedule.episode_length, max_bytes=MAX_FILE_BYTES)
    table, errors, warnings = read_table(data, spec)
    if table is None or errors:
        raise LogInputError(_messages(errors, name))
    sensing = tuple(c for c in SENSED if c in table.header)
    if sensing:  # the sensed context is read (and checked) too: it informs the context noise
        spec = LogSpec((CONTEXT, *sensing), config.schedule.episode_length, max_bytes=MAX_FILE_BYTES)
        table, errors, warnings = read_table(data, spec)
        if table is None or errors:
            raise LogInputError(_messages(errors, name))
    ids = table_participants(table)
    slots = range(int(ids.min()) if ids.size else 0, int(ids.max()) + 1 if ids.size else 1)
    log, errors, more = validate(table, spec, slots, allow_missing=True, round_label="the log")
    if log is None:
        raise LogInputError(_messages(errors, name))
    problems = []
    c = log.obs[:, 0]
    for i in np.flatnonzero((c != 0) & (c != 1))[:20]:
        problems.append(f"{name} line {log.line[i]}, column C: the true context must be 0 or 1 (got {c[i]:g})")
    columns = {col: log.obs[:, 1 + j] for j, col in enumerate(sensing)}
    if "L" in columns:
        bad = np.flatnonzero((columns["L"] != 0) & (columns["L"] != 1))
        for i in bad[:20]:
            problems.append(f"{name} line {log.line[i]}, column L: the inferred context must be 0 or 1 "
                            f"(got {columns['L'][i]:g})")
    bad_reward = (log.reward < 0) & ~log.disengaged
    for i in np.flatnonzero(bad_reward)[:20]:
        problems.append(f"{name} line {log.line[i]}, column reward: a step count is at least 0 (got {log.reward[i]:g})")
    if problems:
        raise LogInputError(problems)
    ignored = [c for c in table.header if c in ("H", "D")]
    warnings = [w for w in warnings + more if "have no rows" not in w and "not used by the study" not in w]
    if ignored:
        warnings.append(f"column(s) {', '.join(ignored)} ignored: habituation and disengagement are latent, "
                        "reconstructed from the logged actions")
    source = {"file": Path(name).name, "sha256": hashlib.sha256(data).hexdigest(), "rows": int(log.num_rows)}
    panel = panel_from_rows(log.slot, log.day, c.astype(np.int64), log.action, log.reward, log.disengaged,
                            log.probability, config.schedule.episode_length, source, columns.get("P"),
                            columns.get("L"))
    gaps = int(((~panel.logged) & (np.arange(panel.days)[None, :] < panel.last[:, None])).sum())
    if gaps:
        warnings.append(f"{gaps} day(s) without a row before a participant's last logged day: taken as days "
                        "without a message")
    check_enough(panel)
    return panel, warnings


def _messages(errors, name: str) -> list[str]:
    out = []
    for e in errors:
        where = f"{name}" + (f" line {e.line}" if e.line is not None else "") + (
            f", column {e.column}" if e.column else "")
        out.append(f"{where}: {e.reason}")
    total = getattr(errors, "total", len(errors))
    if total > len(errors):
        out.append(f"... and {total - len(errors)} more problem(s)")
    return out or [f"{name}: the file cannot be read as a decision log"]


def panel_from_store(db_path: str | Path, rounds: list[int] | None = None) -> tuple[PanelLog, StudyConfig]:
    """The panel of a real study's recorded rounds (all of them, or ``rounds``) and the study's config.

    The study's features must include the true context ``C``; :class:`LogInputError` otherwise, or
    when a round asked for is not recorded.
    """
    import json

    from ..config import feature_names
    from ..storage.store import STATUS_RECORDED, StudyStore

    with StudyStore.open(db_path, readonly=True) as store:
        info = store.study()
        config = info.config
        recorded = [r.round_index for r in store.rounds() if r.status == STATUS_RECORDED]
        wanted = recorded if rounds is None else sorted(set(rounds))
        missing = [r for r in wanted if r not in recorded]
        if missing:
            raise LogInputError([f"--rounds: round(s) {missing} are not recorded in {Path(db_path).name}; recorded: "
                                 f"{recorded or 'none yet'}"])
        names = feature_names(config)
        if CONTEXT not in names:
            raise LogInputError([f"the study's logs have no true context C (its features are {', '.join(names)}); the "
                                 "fit needs C to tell a correctly tailored message from a wrong one"])
        j = names.index(CONTEXT)
        rows = store.query("SELECT slot, day, features_json, action, probability, reward, disengaged FROM observations "
                           f"WHERE round_index IN ({','.join('?' * len(wanted))}) ORDER BY slot, day", wanted) \
            if wanted else []
        digest = hashlib.sha256()
        for r in rows:
            digest.update(repr(r).encode())
    if not rows:
        raise LogInputError([f"{Path(db_path).name} has no recorded rows to fit yet: record a round first "
                             "(`bots study record`)"])
    slot = np.array([r[0] for r in rows])
    day = np.array([r[1] for r in rows])
    features = np.array([json.loads(r[2]) for r in rows], dtype=float).reshape(len(rows), -1)
    context = features[:, j]
    sensed = {c: features[:, names.index(c)] for c in SENSED if c in names}
    panel = panel_from_rows(slot, day, context.astype(np.int64), np.array([r[3] for r in rows]),
                            np.array([r[5] for r in rows], dtype=float), np.array([bool(r[6]) for r in rows]),
                            np.array([np.nan if r[4] is None else r[4] for r in rows], dtype=float),
                            config.schedule.episode_length,
                            {"study": Path(db_path).name, "rounds": wanted, "rows": len(rows),
                             "sha256": digest.hexdigest()}, sensed.get("P"), sensed.get("L"))
    check_enough(panel)
    return panel, config
