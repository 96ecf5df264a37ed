"""Decision-log CSV files: parse, validate, and turn into one round's :class:`RoundOutcome`.

A decision log has one row per participant-day and a header line with these columns (any order;
other columns are ignored with a warning):

=============== ========= ===================================================================
column          required  meaning
=============== ========= ===================================================================
``participant`` yes       the slot number from ``assignments.csv`` (a slot of the pending round)
``day``         yes       0-based day of the participant's episode, ``0 <= day < episode_length``
features        yes       the configured feature columns (``feature_names(config)``, e.g.
                          ``C, H, D``): the observation at decision time, finite numbers
``action``      yes       the action taken, an integer 0..3 (in the MRT round any of the four)
``reward``      yes       the observed reward (step count), a finite number
``probability`` no        the probability of the action taken, in [0, 1]; may be left empty
``disengaged``  no        1 on the day a participant disengaged (left the study), else 0 / empty
=============== ========= ===================================================================

Rules (every violation is reported with its CSV line number - the header is line 1; for a quoted
cell spanning lines, the line the record ends on - the column and the reason; a file with any
error ingests nothing; a report keeps the first :data:`MAX_ERRORS` errors and counts the rest):

* The file is UTF-8 (a BOM is allowed), comma-separated, at most :data:`MAX_FILE_BYTES` bytes and
  :data:`MAX_ROWS` data rows. Numbers are plain decimal / scientific notation; ``nan``, ``inf``,
  empty cells and anything else are rejected, and so is any number whose magnitude exceeds
  :data:`MAX_MAGNITUDE` (1e9). Integers may be written ``3`` or ``3.0``. Cells are
  read as text and converted with Python's exact float parser - never with ``eval`` or pickle - so
  a log written with ``repr`` floats reads back bit for bit.
* Each ``(participant, day)`` appears at most once; rows of one participant may come in any order.
* **Early stopping is valid.** A participant may log fewer than ``episode_length`` days (days may
  also be missing in between; each gap is reported as a warning). Their return is the sum of the
  rewards on the days they logged.
* **Disengagement day.** A row with ``disengaged = 1`` counts toward the return but is *not*
  used for learning (the simulator's ``learn`` mask: the leaving day's reward is 0 and unobserved).
  No row of that participant may follow it. The study app should either mark that day with
  ``disengaged = 1`` or leave the row out; all other rows are learning data.
* **Participants without rows.** By default a slot of the round with no rows at all is an error
  listing the missing slots. With ``allow_missing=True`` such participants are recorded with return
  0 and no learning data (use it for a participant who never started).

Learning data for ``tell`` are the rows with ``disengaged = 0`` in (participant, day) order, as
feature vectors ``[1, features...]``, actions and rewards - the same arrays, in the same order, as
:meth:`CohortTrajectory.learning_data` gives for a simulated round.
"""

from __future__ import annotations

import csv
import io
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from ..config import NUM_ACTIONS, StudyConfig, feature_names
from ..study.core import RoundOutcome

MAX_FILE_BYTES = 50 * 1024 * 1024
MAX_ROWS = 2_000_000
MAX_ERRORS = 100_000  # errors kept in a report; the count of the rest is kept too
MAX_MAGNITUDE = 1e9  # |feature| and |reward| above this are typos or unit errors, and would overflow the regressions

PARTICIPANT, DAY, ACTION, REWARD, PROBABILITY, DISENGAGED = (
    "participant", "day", "action", "reward", "probability", "disengaged")

_NON_NUMERIC = re.compile(r"[^0-9.eE+\-\x20\t\x00]")  # characters no plain decimal number contains
_NUMBER = re.compile(r"\s*[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?\s*", re.ASCII)  # ASCII digits only
_NON_FINITE = {"nan", "inf", "infinity"}


class LogError(NamedTuple):
    """One problem: CSV ``line`` (header = 1; None for file-level problems), ``column`` and ``reason``."""

    line: int | None
    column: str | None
    reason: str


@dataclass(frozen=True)
class LogSpec:
    """What a decision log of one study must look like."""

    feature_columns: tuple[str, ...]
    episode_length: int
    num_actions: int = NUM_ACTIONS
    max_bytes: int = MAX_FILE_BYTES
    max_rows: int = MAX_ROWS

    @classmethod
    def from_config(cls, config: StudyConfig) -> LogSpec:
        return cls(tuple(feature_names(config)), config.schedule.episode_length)

    @property
    def required(self) -> tuple[str, ...]:
        return (PARTICIPANT, DAY, *self.feature_columns, ACTION, REWARD)

    @property
    def known(self) -> tuple[str, ...]:
        return (*self.required, PROBABILITY, DISENGAGED)


@dataclass
class LogTable:
    """A structurally sound CSV: its header, each known column's cells as text, and CSV line numbers."""

    header: tuple[str, ...]
    columns: dict[str, list[str]]
    lines: np.ndarray  # (n,) int64

    @property
    def num_rows(self) -> int:
        return int(self.lines.size)


@dataclass
class DecisionLog:
    """Validated rows of one round, sorted by (participant slot, day); arrays of length ``n``.

    ``obs (n, F-1)`` are the feature columns, ``probability`` is NaN where not logged.
    """

    slot: np.ndarray
    day: np.ndarray
    obs: np.ndarray
    action: np.ndarray
    probability: np.ndarray
    reward: np.ndarray
    disengaged: np.ndarray  # bool
    line: np.ndarray

    @property
    def num_rows(self) -> int:
        return int(self.slot.size)

    def learning_data(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(features (k, F) = [1, obs], actions (k,), rewards (k,))`` of the rows not marked disengaged."""
        keep = ~self.disengaged
        obs = self.obs[keep]
        features = np.concatenate([np.ones((obs.shape[0], 1)), obs], axis=1)
        return features, self.action[keep].astype(np.int64), self.reward[keep]

    def returns(self, slots: range, episode_length: int) -> np.ndarray:
        """Per-participant return ``(B,)`` over ``slots``: the sum of the logged rewards.

        Summed over a ``(B, episode_length)`` array with zeros on unlogged days - the same
        reduction as :attr:`CohortTrajectory.returns`, so simulated rounds agree bit for bit.
        """
        grid = np.zeros((len(slots), episode_length))
        grid[self.slot - slots.start, self.day] = self.reward
        return grid.sum(axis=1)

    def days_logged(self, slots: range) -> np.ndarray:
        return np.bincount(self.slot - slots.start, minlength=len(slots))

    def disengaged_participants(self, slots: range) -> np.ndarray:
        return np.bincount(self.slot - slots.start, weights=self.disengaged, minlength=len(slots)) > 0

    def outcome(self, slots: range, episode_length: int) -> RoundOutcome:
        """The :class:`RoundOutcome` for ``Study.tell``."""
        f, a, r = self.learning_data()
        return RoundOutcome(returns=self.returns(slots, episode_length), features=f, actions=a, rewards=r)


class ErrorList(list):
    """The errors kept (at most :data:`MAX_ERRORS`) with ``total``, the count of all that were found."""

    total: int = 0


def error_total(errors: list[LogError]) -> int:
    """How many errors there were (more than ``len(errors)`` when the list was capped)."""
    return max(len(errors), getattr(errors, "total", 0))


class _Problems:
    """Collects :class:`LogError` s, keeping at most :data:`MAX_ERRORS` but counting all."""

    def __init__(self) -> None:
        self.items: list[LogError] = []
        self.count = 0

    def add(self, line: int | None, column: str | None, reason: str) -> None:
        self.count += 1
        if len(self.items) < MAX_ERRORS:
            self.items.append(LogError(None if line is None else int(line), column, reason))

    def sorted(self) -> ErrorList:
        out = ErrorList(sorted(self.items, key=lambda e: (-1 if e.line is None else e.line, e.column or "")))
        out.total = self.count
        return out


def _show(cell: str) -> str:
    return repr(cell if len(cell) <= 40 else cell[:37] + "...")


# ---------------------------------------------------------------------- reading
def read_table(data: bytes, spec: LogSpec) -> tuple[LogTable | None, list[LogError], list[str]]:
    """Decode and split a CSV file into a :class:`LogTable`.

    Returns ``(table, errors, warnings)``; ``table`` is None when the file as a whole is unusable
    (too large, not UTF-8, no header, missing or repeated columns, too many rows). Rows with the
    wrong number of fields are errors and are left out of the table.
    """
    if len(data) > spec.max_bytes:
        return None, [LogError(None, None, f"file is {len(data):,} bytes; the limit is {spec.max_bytes:,}")], []
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        return None, [LogError(None, None, f"not UTF-8 text (invalid byte at offset {exc.start})")], []
    rows, lines, problems = _split_rows(text, spec)
    if problems.count and not rows and not lines:
        return None, problems.sorted(), []
    if not rows:
        return None, [LogError(None, None, "the file is empty (no header line)")], []
    header = tuple(h.strip() for h in rows[0])
    head_errors, warnings = _check_header(header, spec)
    if head_errors:
        return None, head_errors, warnings
    body, body_lines = rows[1:], lines[1:]
    if not body:
        return None, [LogError(None, None, "no data rows after the header")], warnings
    good = [i for i, r in enumerate(body) if len(r) == len(header)]
    for i, r in enumerate(body):
        if len(r) != len(header):
            problems.add(body_lines[i], None, f"expected {len(header)} fields, found {len(r)}")
    columns = _columns([body[i] for i in good], header, spec)
    return LogTable(header, columns, np.asarray([body_lines[i] for i in good], dtype=np.int64)), problems.sorted(), warnings


def _split_rows(text: str, spec: LogSpec) -> tuple[list[list[str]], list[int], _Problems]:
    """Non-blank CSV records and their line numbers (the physical line a record ends on)."""
    problems = _Problems()
    reader = csv.reader(io.StringIO(text, newline=""), strict=True)
    rows: list[list[str]] = []
    lines: list[int] = []
    try:
        for row in reader:
            if not row or (len(row) == 1 and not row[0].strip()):
                continue
            rows.append(row)
            lines.append(reader.line_num)
            if len(rows) > spec.max_rows + 1:
                problems.add(None, None, f"more than {spec.max_rows:,} data rows; split the log or raise the limit")
                return [], [], problems
    except csv.Error as exc:
        problems.add(None, None, f"not a readable CSV file (line {reader.line_num}: {exc})")
        return [], [], problems
    return rows, lines, problems


def _check_header(header: tuple[str, ...], spec: LogSpec) -> tuple[list[LogError], list[str]]:
    errors: list[LogError] = []
    repeated = sorted({h for h in header if header.count(h) > 1})
    if repeated:
        errors.append(LogError(1, None, f"repeated column(s): {', '.join(repeated)}"))
    missing = [c for c in spec.required if c not in header]
    hint = ""
    if len(header) == 1 and ";" in header[0]:
        hint = " (the file looks semicolon-separated; columns must be separated by commas)"
    for c in missing:
        errors.append(LogError(1, c, f"missing required column {c!r}{hint}; found columns: {', '.join(header)}"))
    extra = [h for h in header if h not in spec.known]
    warnings = [f"ignored column(s) not used by the study: {', '.join(extra)}"] if extra and not missing else []
    return errors, warnings


def _columns(rows: list[list[str]], header: tuple[str, ...], spec: LogSpec) -> dict[str, list[str]]:
    if not rows:
        return {c: [] for c in header if c in spec.known}
    transposed = list(zip(*rows))
    return {name: list(transposed[j]) for j, name in enumerate(header) if name in spec.known}


# ---------------------------------------------------------------------- cell conversion
def parse_numbers(cells: Sequence[str]) -> tuple[np.ndarray, dict[int, str]]:
    """Finite floats of ``cells`` ``(n,)`` and ``{index: reason}`` for the cells that are not.

    Fast path: when no cell has a character outside ``0-9 . e E + -`` and blanks, the whole column is
    converted at once; otherwise (or when that fails) cell by cell with a reason per bad cell.
    Bad cells hold 0.0 in the returned array.
    """
    if not _NON_NUMERIC.search("\x00".join(cells)):
        try:
            values = np.array(cells, dtype=float)
        except ValueError:
            pass
        else:
            if (np.abs(values) <= MAX_MAGNITUDE).all():  # also False for NaN/inf
                return values, {}
    return _parse_cells(cells)


def _parse_cells(cells: Sequence[str]) -> tuple[np.ndarray, dict[int, str]]:
    values = np.zeros(len(cells))
    bad: dict[int, str] = {}
    for i, cell in enumerate(cells):
        text = cell.strip()
        if _NUMBER.fullmatch(cell):
            v = float(text)
            if abs(v) <= MAX_MAGNITUDE:
                values[i] = v
                continue
            if np.isfinite(v):
                bad[i] = f"out of range: the magnitude must be at most {MAX_MAGNITUDE:g} (got {_show(cell)})"
            else:
                bad[i] = f"not a finite number (got {_show(cell)})"
        elif not text:
            bad[i] = "missing value"
        elif text.lower().lstrip("+-") in _NON_FINITE:
            bad[i] = f"NaN/inf is not allowed (got {_show(cell)})"
        else:
            bad[i] = f"not a number (got {_show(cell)})"
    return values, bad


def parse_integers(cells: Sequence[str], low: int, high: int, what: str) -> tuple[np.ndarray, dict[int, str]]:
    """Integers of ``cells`` in ``[low, high]`` (``"3"`` or ``"3.0"``) and ``{index: reason}``."""
    return _integers(cells, lambda v: (v >= low) & (v <= high), f"{what} must be an integer",
                     lambda cell: f"{what} {cell} out of range {low}..{high}")


def _integers(cells: Sequence[str], in_range, not_integer: str, out_of_range) -> tuple[np.ndarray, dict[int, str]]:
    """Parse ``cells`` as integers; ``in_range(values)`` marks the allowed ones, the messages name the others."""
    values, bad = parse_numbers(cells)
    integral = np.floor(values) == values
    allowed = in_range(values)
    for i in np.nonzero(~(integral & allowed))[0]:
        i = int(i)
        if i in bad:
            continue
        bad[i] = f"{not_integer} (got {_show(cells[i])})" if not integral[i] else out_of_range(cells[i].strip())
    return _as_int(values), bad


# ---------------------------------------------------------------------- validation
def table_participants(table: LogTable) -> np.ndarray:
    """The participant numbers of a table that parse as non-negative integers (to find its round)."""
    values, bad = parse_numbers(table.columns[PARTICIPANT])
    ok = np.ones(values.size, dtype=bool)
    ok[list(bad)] = False
    ok &= (values >= 0) & (np.floor(values) == values) & (values < 2.0**62)
    return values[ok].astype(np.int64)


def validate(table: LogTable, spec: LogSpec, slots: range, allow_missing: bool = False,
             round_label: str = "the round") -> tuple[DecisionLog | None, list[LogError], list[str]]:
    """Check every row of ``table`` against ``spec`` and the round's participant ``slots``.

    Returns ``(log, errors, warnings)``; ``log`` is None when there is any error. ``errors`` lists
    every bad cell and row (capped at :data:`MAX_ERRORS`); see the module docstring for the rules.
    """
    problems = _Problems()
    lines = table.lines
    good: dict[str, np.ndarray] = {}

    def take(column: str, parsed: tuple[np.ndarray, dict[int, str]]) -> np.ndarray:
        values, bad = parsed
        mask = np.ones(table.num_rows, dtype=bool)
        for i, reason in bad.items():
            problems.add(lines[i], column, reason)
            mask[i] = False
        good[column] = mask
        return values

    cols = table.columns
    slot = take(PARTICIPANT, _participants(cols[PARTICIPANT], slots, round_label))
    day = take(DAY, parse_integers(cols[DAY], 0, spec.episode_length - 1, "day"))
    obs = np.zeros((table.num_rows, len(spec.feature_columns)))
    for j, c in enumerate(spec.feature_columns):
        obs[:, j] = take(c, parse_numbers(cols[c]))
    action = take(ACTION, parse_integers(cols[ACTION], 0, spec.num_actions - 1, "action"))
    reward = take(REWARD, parse_numbers(cols[REWARD]))
    probability = take(PROBABILITY, _probabilities(cols.get(PROBABILITY), table.num_rows))
    disengaged = take(DISENGAGED, _flags(cols.get(DISENGAGED), table.num_rows)).astype(bool)

    keyed = good[PARTICIPANT] & good[DAY]
    order = np.lexsort((day, slot))
    _check_duplicates(slot[order], day[order], lines[order], keyed[order], problems)
    _check_after_disengagement(slot[order], day[order], lines[order], disengaged[order],
                               keyed[order] & good[DISENGAGED][order], problems)
    missing = sorted(set(slots) - set(slot[good[PARTICIPANT]].tolist()))
    if missing and not allow_missing:
        problems.add(None, PARTICIPANT, f"no rows for participant(s) {_ranges(missing)} of {round_label} (slots "
                                        f"{slots.start}..{slots.stop - 1}); record them with return 0 via "
                                        "allow_missing (`--allow-missing`) if they never started")
    if problems.count:
        return None, problems.sorted(), []
    log = DecisionLog(slot[order], day[order], obs[order], action[order], probability[order], reward[order],
                      disengaged[order], lines[order])
    warnings = _gap_warnings(log)
    if missing:
        warnings.append(f"participant(s) {_ranges(missing)} have no rows: recorded with return 0 and no learning data")
    return log, [], warnings


def _participants(cells: list[str], slots: range, round_label: str) -> tuple[np.ndarray, dict[int, str]]:
    return _integers(cells, lambda v: (v >= slots.start) & (v < slots.stop),
                     "participant must be an integer slot number",
                     lambda cell: (f"unknown participant {cell}: not a slot of {round_label} "
                                   f"(slots {slots.start}..{slots.stop - 1})"))


def _as_int(values: np.ndarray) -> np.ndarray:
    return np.where(np.abs(values) < 2.0**62, values, 0.0).astype(np.int64)


def _probabilities(cells: list[str] | None, n: int) -> tuple[np.ndarray, dict[int, str]]:
    if cells is None:
        return np.full(n, np.nan), {}
    blank = np.array([not c.strip() for c in cells], dtype=bool)
    values, bad = parse_numbers(cells)
    values[blank] = np.nan
    for i in np.nonzero(blank)[0]:
        bad.pop(int(i), None)
    for i in np.nonzero(~blank & ((values < 0) | (values > 1)))[0]:
        bad.setdefault(int(i), f"probability {cells[int(i)].strip()} outside [0, 1]")
    return values, bad


def _flags(cells: list[str] | None, n: int) -> tuple[np.ndarray, dict[int, str]]:
    if cells is None:
        return np.zeros(n, dtype=np.int64), {}
    blank = [i for i, c in enumerate(cells) if not c.strip()]
    filled = list(cells)
    for i in blank:
        filled[i] = "0"
    values, bad = parse_integers(filled, 0, 1, "disengaged")
    return values, {i: r.replace("out of range 0..1", "must be 0 or 1") for i, r in bad.items()}


def _check_duplicates(slot: np.ndarray, day: np.ndarray, lines: np.ndarray, ok: np.ndarray,
                      problems: _Problems) -> None:
    """Rows whose (participant, day) repeats an earlier line; arrays sorted stably by (slot, day)."""
    idx = np.nonzero(ok)[0]
    s, d, ln = slot[idx], day[idx], lines[idx]
    if s.size < 2:
        return
    starts = np.r_[True, (s[1:] != s[:-1]) | (d[1:] != d[:-1])]
    first = np.maximum.accumulate(np.where(starts, np.arange(s.size), 0))
    for k in np.nonzero(~starts)[0]:
        problems.add(ln[k], DAY, f"duplicate (participant {s[k]}, day {d[k]}): also on line {ln[first[k]]}")


def _check_after_disengagement(slot: np.ndarray, day: np.ndarray, lines: np.ndarray, disengaged: np.ndarray,
                               ok: np.ndarray, problems: _Problems) -> None:
    """Rows of a participant on a later day than a row marked ``disengaged = 1``."""
    leaving: dict[int, tuple[int, int]] = {}
    for k in np.nonzero(ok & disengaged)[0]:
        leaving.setdefault(int(slot[k]), (int(day[k]), int(lines[k])))
    if not leaving:
        return
    for k in np.nonzero(ok)[0]:
        hit = leaving.get(int(slot[k]))
        if hit is not None and day[k] > hit[0]:
            problems.add(lines[k], DAY, f"participant {slot[k]} disengaged on day {hit[0]} (line {hit[1]}); "
                                        f"no later day may follow (got day {day[k]})")


def _gap_warnings(log: DecisionLog) -> list[str]:
    out = []
    if log.num_rows == 0:
        return out
    starts = np.r_[0, np.nonzero(np.diff(log.slot))[0] + 1]
    for s, e in zip(starts, np.r_[starts[1:], log.num_rows]):
        days = log.day[s:e]
        expected = np.arange(days[-1] + 1)
        if days.size != expected.size:
            gaps = sorted(set(expected.tolist()) - set(days.tolist()))
            out.append(f"participant {log.slot[s]}: no rows for day(s) {_ranges(gaps)} (before day {days[-1]})")
    return out


def _ranges(values: Sequence[int]) -> str:
    """``[1, 2, 3, 7]`` -> ``"1-3, 7"``."""
    parts, values = [], sorted(values)
    i = 0
    while i < len(values):
        j = i
        while j + 1 < len(values) and values[j + 1] == values[j] + 1:
            j += 1
        parts.append(str(values[i]) if i == j else f"{values[i]}-{values[j]}")
        i = j + 1
    return ", ".join(parts)


# ---------------------------------------------------------------------- writing
def log_header(spec: LogSpec) -> list[str]:
    """The column order :func:`write_log_rows` uses."""
    return [PARTICIPANT, DAY, *spec.feature_columns, ACTION, PROBABILITY, REWARD, DISENGAGED]


def format_float(x: float) -> str:
    """``repr`` of a float: the shortest text that reads back to the same double."""
    return repr(float(x))


def write_log_rows(out: io.TextIOBase, spec: LogSpec, slot: np.ndarray, day: np.ndarray, obs: np.ndarray,
                   action: np.ndarray, probability: np.ndarray, reward: np.ndarray, disengaged: np.ndarray) -> None:
    """Write a decision log (header and one row per entry, floats exact) to a text stream."""
    w = csv.writer(out, lineterminator="\n")
    w.writerow(log_header(spec))
    f = format_float
    for k in range(slot.size):
        p = "" if np.isnan(probability[k]) else f(probability[k])
        w.writerow([int(slot[k]), int(day[k]), *map(f, obs[k]), int(action[k]), p, f(reward[k]), int(disengaged[k])])


@dataclass
class IngestReport:
    """The result of recording one decision log.

    ``status``: ``recorded`` (new round data), ``replaced`` (a recorded round's data replaced),
    ``unchanged`` (the identical file was already recorded: nothing written) or ``rejected``
    (nothing written; see ``errors``). ``errors`` are ``(line, column, reason)`` tuples (line and
    column None for file-level problems), at most :data:`MAX_ERRORS` of ``error_count``.
    """

    status: str
    round_index: int | None = None
    rows: int = 0
    participants: int = 0
    errors: list[LogError] = field(default_factory=list)
    error_count: int = 0
    warnings: list[str] = field(default_factory=list)
    message: str = ""
    source_name: str = ""
    sha256: str = ""
    mean_return: float | None = None

    @property
    def ok(self) -> bool:
        return self.status != "rejected"

    def format_errors(self, limit: int = 50) -> str:
        """A plain-text table ``line | column | reason`` of the first ``limit`` errors and a count of the rest."""
        shown = self.errors[:limit]
        rows = [("line", "column", "reason")] + [("-" if e.line is None else str(e.line), e.column or "-", e.reason)
                                                for e in shown]
        w0 = max(len(r[0]) for r in rows)
        w1 = max(len(r[1]) for r in rows)
        text = "\n".join(f"{a:>{w0}}  {b:<{w1}}  {c}" for a, b, c in rows)
        rest = max(self.error_count, len(self.errors)) - len(shown)
        if rest > 0:
            text += f"\n... and {rest:,} more error(s)"
        return text
