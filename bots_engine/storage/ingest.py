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
``probability`` no        the probability of the action taken, in [0, 1]; may be left empty; in
                          the MRT round it must be the round's randomisation of that action
                          (within :data:`PROBABILITY_TOLERANCE` = 0.01, for rounding)
``disengaged``  no        1 on the day a participant disengaged (left the study), else 0 / empty
=============== ========= ===================================================================

Rules (every violation is reported with its CSV line number - the header is line 1; for a quoted
cell spanning lines, the line the record ends on - the column and the reason; a file with any
error ingests nothing):

* **Bounds, checked before the work they bound:** at most :data:`MAX_FILE_BYTES` bytes (50 MiB, the
  dashboard's upload limit), :data:`MAX_ROWS` data rows, :data:`MAX_LINE_CHARS` characters per line
  and :attr:`LogSpec.max_columns` columns (the study's own columns and :data:`COLUMN_ALLOWANCE`
  = 50 others); a report lists the first :data:`MAX_ERRORS` problems by line and counts the rest, and a
  message names at most :data:`MAX_NAMES_SHOWN` columns. Reading and validating are one pass each,
  linear in the file's size; only the study's columns are kept, packed as text (:class:`Cells`),
  so memory stays a small multiple of the file's size.
* The file is UTF-8 (a BOM is allowed) and comma-separated. Numbers are plain decimal /
  scientific notation; ``nan``, ``inf``, empty cells and anything else are rejected, and so is any
  number whose magnitude exceeds :data:`MAX_MAGNITUDE` (1e9). Integers may be written ``3`` or ``3.0``. Cells are
  read as text and converted with Python's exact float parser - never with ``eval`` or pickle - so
  a log written with ``repr`` floats reads back bit for bit.
* Each ``(participant, day)`` appears at most once (found by one sort of the keys, never a copy of
  the rows); rows of one participant may come in any order.
* **Early stopping is valid.** A participant may log fewer than ``episode_length`` days (days may
  also be missing in between; each gap is reported as a warning, for the first
  :data:`MAX_GAP_WARNINGS` participants and a count of the rest). Their return is the sum of the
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

import array
import bisect
import csv
import re
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import IO, NamedTuple, cast

import numpy as np

from ..config import NUM_ACTIONS, StudyConfig, feature_names
from ..study.core import RoundOutcome

MAX_FILE_BYTES = 50 * 1024 * 1024  # = the dashboard's upload limit (.streamlit/config.toml: maxUploadSize = 50 MB)
MAX_ROWS = 2_000_000
MAX_ERRORS = 200  # problems listed in a report (the first ones, by line); the count of all of them is kept too
COLUMN_ALLOWANCE = 50  # columns a log may have besides the study's own (ignored, with a warning)
MAX_LINE_CHARS = 1 << 20  # one physical line of a log; a row of a decision log is a few hundred characters
PROBABILITY_TOLERANCE = 0.01  # a logged probability may differ from the MRT's randomisation by this (rounding)
MAX_NAMES_SHOWN = 20  # column names / participants listed in one message; the rest are counted
MAX_GAP_WARNINGS = 20
MAX_MAGNITUDE = 1e9  # |feature| and |reward| above this are typos or unit errors, and would overflow the regressions

PARTICIPANT, DAY, ACTION, REWARD, PROBABILITY, DISENGAGED = (
    "participant", "day", "action", "reward", "probability", "disengaged")

_NON_NUMERIC = re.compile(r"[^0-9.eE+\-\x20\t\x00]")  # characters no plain decimal number contains
_NUMBER = re.compile(r"\s*[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?\s*", re.ASCII)  # ASCII digits only
_NON_FINITE = {"nan", "inf", "infinity"}
_LINE = re.compile(r"[^\r\n]*(?:\r\n|\r|\n)|[^\r\n]+\Z")  # one physical line, with its ending
_LINE_END = re.compile(r"[\r\n]")
_OTHER_BREAKS = re.compile("[\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029]")  # str.splitlines breaks there, csv does not
_BLOCK_CHARS = 4 * MAX_LINE_CHARS  # text split into lines at a time
_CHUNK_ROWS = 8192  # rows gathered before their cells are packed into a column's chunk
_SEP = "\x00"  # separates the cells packed into one string (a NUL inside a cell becomes U+FFFD: never a number)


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
    column_allowance: int = COLUMN_ALLOWANCE

    @classmethod
    def from_config(cls, config: StudyConfig) -> LogSpec:
        return cls(tuple(feature_names(config)), config.schedule.episode_length)

    @property
    def required(self) -> tuple[str, ...]:
        return (PARTICIPANT, DAY, *self.feature_columns, ACTION, REWARD)

    @property
    def known(self) -> tuple[str, ...]:
        return (*self.required, PROBABILITY, DISENGAGED)

    @property
    def max_columns(self) -> int:
        """The most columns a log of this study may have: its own (:attr:`known`) and :attr:`column_allowance` others."""
        return len(self.known) + self.column_allowance


class Cells(Sequence):
    """One column's cells as text, packed: chunks of cells joined by NUL into one string each.

    A sequence of ``str`` (``len``, indexing, iteration), stored in about the size of its text
    rather than one Python object per cell; :meth:`chunks` yields it chunk by chunk.
    """

    def __init__(self, cells: Sequence[str] = ()) -> None:
        self._chunks: list[str] = []
        self._starts: list[int] = []
        self._n = 0
        self._cache: tuple[int, list[str]] = (-1, [])
        for start in range(0, len(cells), _CHUNK_ROWS):
            self.extend(cells[start:start + _CHUNK_ROWS])

    def extend(self, cells: Sequence[str]) -> None:
        """Append ``cells`` as one chunk."""
        if not len(cells):
            return
        joined = _SEP.join(cells)
        if joined.count(_SEP) != len(cells) - 1:
            joined = _SEP.join(c.replace(_SEP, "\ufffd") for c in cells)
        self._chunks.append(joined)
        self._starts.append(self._n)
        self._n += len(cells)

    def __len__(self) -> int:
        return self._n

    def _chunk(self, k: int) -> list[str]:
        if self._cache[0] != k:
            self._cache = (k, self._chunks[k].split(_SEP))
        return self._cache[1]

    def __getitem__(self, i):  # type: ignore[override]
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(self._n))]
        if i < 0:
            i += self._n
        if not 0 <= i < self._n:
            raise IndexError(i)
        k = bisect.bisect_right(self._starts, i) - 1
        return self._chunk(k)[i - self._starts[k]]

    def __iter__(self) -> Iterator[str]:
        for joined in self._chunks:
            yield from joined.split(_SEP)

    def chunks(self) -> Iterator[tuple[int, str, list[str]]]:
        """``(index of the first cell, the chunk's cells joined by NUL, the cells)`` per chunk."""
        for k, joined in enumerate(self._chunks):
            yield self._starts[k], joined, joined.split(_SEP)


def _chunks_of(cells: Sequence[str]) -> Iterator[tuple[int, str, list[str]]]:
    if isinstance(cells, Cells):
        yield from cells.chunks()
        return
    for start in range(0, len(cells), _CHUNK_ROWS):
        part = list(cells[start:start + _CHUNK_ROWS])
        yield start, _SEP.join(part), part


@dataclass
class LogTable:
    """A structurally sound CSV: its header, each known column's cells as text, and CSV line numbers."""

    header: tuple[str, ...]
    columns: dict[str, Sequence[str]]  # :class:`Cells` when read by :func:`read_table`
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


def first_errors(errors: list[LogError], total: int | None = None) -> ErrorList:
    """``errors`` sorted by line and column, the first :data:`MAX_ERRORS` kept, ``total`` (default: all) counted."""
    out = ErrorList(sorted(errors, key=_error_key)[:MAX_ERRORS])
    out.total = max(len(errors), total or 0)
    return out


def _error_key(e: LogError) -> tuple:
    return (-1 if e.line is None else e.line, e.column or "")


class _Problems:
    """Collects :class:`LogError` s: keeps the first :data:`MAX_ERRORS` by line (and column), counts all."""

    def __init__(self) -> None:
        self.items: list[LogError] = []
        self.count = 0

    def add(self, line: int | None, column: str | None, reason: str) -> None:
        self.count += 1
        self.items.append(LogError(None if line is None else int(line), column, reason))
        if len(self.items) >= 4 * MAX_ERRORS:
            self.items = sorted(self.items, key=_error_key)[:MAX_ERRORS]

    def add_rows(self, rows: np.ndarray, lines: np.ndarray, column: str | None, reason: Callable[[int], str]) -> None:
        """Problems at the table rows ``rows``; ``reason(row)`` is only called for the ones that can be listed."""
        rows = np.asarray(rows, dtype=np.int64)
        if not rows.size:
            return
        first = rows[np.argsort(lines[rows], kind="stable")[:MAX_ERRORS]]
        for k in first.tolist():
            self.add(int(lines[k]), column, reason(k))
        self.count += int(rows.size - first.size)

    def sorted(self) -> ErrorList:
        return first_errors(self.items, self.count)


class BadCells:
    """The cells of a column that are not valid: ``mask`` (all of them), ``reasons`` (the first :data:`MAX_ERRORS`)."""

    def __init__(self, n: int) -> None:
        self.mask = np.zeros(n, dtype=bool)
        self.reasons: dict[int, str] = {}
        self._last = -1  # the highest index with a reason kept

    @property
    def count(self) -> int:
        return int(self.mask.sum())

    def add(self, index: int, reason, *args) -> None:
        """Mark cell ``index`` bad; ``reason`` is a text, or a function of ``args`` called only if it is listed."""
        if self.mask[index]:
            return
        self.mask[index] = True
        if len(self.reasons) < MAX_ERRORS or index < self._last:
            self.reasons[index] = reason(*args) if callable(reason) else reason
            self._trim()

    def add_many(self, indices: np.ndarray, reason: Callable[[int], str]) -> None:
        """Mark ``indices`` bad; ``reason(i)`` is only called for the ones among the first :data:`MAX_ERRORS`."""
        indices = np.asarray(indices, dtype=np.int64)
        indices = np.sort(indices[~self.mask[indices]])
        self.mask[indices] = True
        for i in indices[:MAX_ERRORS].tolist():
            if len(self.reasons) < MAX_ERRORS or i < self._last:
                self.reasons[i] = reason(i)
        self._trim()

    def _trim(self) -> None:
        if len(self.reasons) > MAX_ERRORS:
            self.reasons = dict(sorted(self.reasons.items())[:MAX_ERRORS])
        self._last = max(self.reasons, default=-1)

    def items(self):
        return self.reasons.items()

    def __contains__(self, index: int) -> bool:
        return bool(self.mask[index])

    def __len__(self) -> int:
        return self.count


def _show(cell: str) -> str:
    return repr(cell if len(cell) <= 40 else cell[:37] + "...")


def _names(names: Sequence[str], limit: int = MAX_NAMES_SHOWN) -> str:
    """``a, b, c`` - the first ``limit`` names (each cut to 40 characters) and a count of the rest."""
    shown = [n if len(n) <= 40 else n[:37] + "..." for n in names[:limit]]
    rest = len(names) - len(shown)
    return ", ".join(shown) + (f", ... and {rest:,} more" if rest > 0 else "")


# ---------------------------------------------------------------------- reading
class _Refused(Exception):
    """The file as a whole is unusable (the message says why)."""


def _physical_lines(text: str, header_seen: list[bool]) -> Iterator[str]:
    """The lines of ``text`` with their endings (``\n``, ``\r\n`` or ``\r``, as the csv module reads them).

    Cut into blocks of whole lines and split in C; a line longer than :data:`MAX_LINE_CHARS` is
    refused before it is parsed (:class:`_Refused`), so no single record can cost more than that.
    """
    n, pos, number = len(text), 0, 0
    while pos < n:
        end = min(n, pos + _BLOCK_CHARS)
        if end < n:
            cut = max(text.rfind("\n", pos, end), text.rfind("\r", pos, end))
            if cut < pos:  # no line ends in a whole block: that line is far too long
                _too_long(text, pos, number + 1, header_seen[0])
            end = cut + 1
            if text[cut] == "\r" and end < n and text[end] == "\n":
                end += 1
        block = text[pos:end]
        lines = block.splitlines(keepends=True) if not _OTHER_BREAKS.search(block) else [
            m.group() for m in _LINE.finditer(block)]  # splitlines also breaks at \v, \f, \x1c.., U+2028..: csv does not
        if max(map(len, lines), default=0) > MAX_LINE_CHARS:
            k = next(k for k, line in enumerate(lines) if len(line) > MAX_LINE_CHARS)
            yield from lines[:k]  # the lines before it are read first (the header among them, or not)
            _too_long(text, pos + sum(map(len, lines[:k])), number + k + 1, header_seen[0])
        number += len(lines)
        pos = end
        yield from lines


def _too_long(text: str, start: int, number: int, in_body: bool) -> None:
    m = _LINE_END.search(text, start)
    stop = len(text) if m is None else m.start()
    if not in_body:
        raise _Refused(f"the header line is {stop - start:,} characters long ({text.count(',', start, stop) + 1:,} "
                       f"columns, counting commas); the limit is {MAX_LINE_CHARS:,} characters")
    raise _Refused(f"line {number} is {stop - start:,} characters long; the limit for a line of a decision log is "
                   f"{MAX_LINE_CHARS:,}")


def read_table(data: bytes, spec: LogSpec) -> tuple[LogTable | None, list[LogError], list[str]]:
    """Decode and split a CSV file into a :class:`LogTable`, in one pass, linear in the file's size.

    Returns ``(table, errors, warnings)``; ``table`` is None when the file as a whole is unusable
    (too large, not UTF-8, no header, more than :attr:`LogSpec.max_columns` columns, missing or
    repeated columns, a line over :data:`MAX_LINE_CHARS` characters, too many rows) - checked
    before the rows are read where the bound allows. Rows with the wrong number of fields are
    errors and are left out of the table. Only the study's own columns are kept, packed as text
    (:class:`Cells`).
    """
    if len(data) > spec.max_bytes:
        return None, [LogError(None, None, f"file is {len(data):,} bytes; the limit is {spec.max_bytes:,}")], []
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        return None, [LogError(None, None, f"not UTF-8 text (invalid byte at offset {exc.start})")], []
    problems = _Problems()
    header_seen = [False]
    reader = csv.reader(_physical_lines(text, header_seen), strict=True)
    header: tuple[str, ...] | None = None
    warnings: list[str] = []
    try:
        for row in reader:
            if row and not (len(row) == 1 and not row[0].strip()):
                header = tuple(h.strip() for h in row)
                break
        header_seen[0] = True
        if header is None:
            return None, [LogError(None, None, "the file is empty (no header line)")], []
        head_errors, warnings = _check_header(header, spec)
        if head_errors:
            return None, head_errors, warnings
        columns, lines = _read_rows(reader, header, spec, problems)
    except _Refused as exc:
        return None, [LogError(None, None, str(exc))], warnings
    except csv.Error as exc:
        return None, [LogError(None, None, f"not a readable CSV file (line {reader.line_num}: {exc})")], warnings
    if not lines.size and not problems.count:
        return None, [LogError(None, None, "no data rows after the header")], warnings
    return LogTable(header, cast("dict[str, Sequence[str]]", columns), lines), problems.sorted(), warnings


def _read_rows(reader, header: tuple[str, ...], spec: LogSpec, problems: _Problems) -> tuple[dict[str, Cells], np.ndarray]:
    """The known columns' cells of every row with as many fields as the header, packed chunk by chunk."""
    width = len(header)
    wanted = [(name, j) for j, name in enumerate(header) if name in spec.known]
    columns = {name: Cells() for name, _ in wanted}
    lines = array.array("q")
    batch: list[list[str]] = []
    batch_lines: list[int] = []
    rows = 0

    def flush() -> None:
        if not batch:
            return
        cells = list(zip(*batch))  # every row of the batch has the header's width
        for name, j in wanted:
            columns[name].extend(cells[j])
        lines.extend(batch_lines)
        batch.clear()
        batch_lines.clear()

    for row in reader:
        if not row or (len(row) == 1 and not row[0].strip()):
            continue
        rows += 1
        if len(row) != width:
            if rows > spec.max_rows:
                break
            problems.add(reader.line_num, None, f"expected {width} fields, found {len(row):,}")
            continue
        batch.append(row)
        batch_lines.append(reader.line_num)
        if len(batch) >= _CHUNK_ROWS:
            if rows > spec.max_rows:
                break
            flush()
    if rows > spec.max_rows:
        raise _Refused(f"more than {spec.max_rows:,} data rows; split the log or raise the limit")
    flush()
    return columns, np.frombuffer(lines, dtype=np.int64).copy() if len(lines) else np.zeros(0, dtype=np.int64)


def _check_header(header: tuple[str, ...], spec: LogSpec) -> tuple[list[LogError], list[str]]:
    if len(header) > spec.max_columns:
        return [LogError(1, None, f"the header has {len(header):,} columns; a decision log of this study has at most "
                                  f"{spec.max_columns}: its {len(spec.known)} columns ({', '.join(spec.known)}) and up "
                                  f"to {spec.column_allowance} others (which are ignored)")], []
    errors: list[LogError] = []
    counts = Counter(header)
    repeated = sorted(h for h, n in counts.items() if n > 1)
    if repeated:
        errors.append(LogError(1, None, f"repeated column(s): {_names(repeated)}"))
    missing = [c for c in spec.required if c not in counts]
    hint = ""
    if len(header) == 1 and ";" in header[0]:
        hint = " (the file looks semicolon-separated; columns must be separated by commas)"
    for c in missing:
        errors.append(LogError(1, c, f"missing required column {c!r}{hint}; found columns: {_names(header)}"))
    known = set(spec.known)
    extra = [h for h in header if h not in known]
    warnings = [f"ignored column(s) not used by the study: {_names(extra)}"] if extra and not missing else []
    return errors, warnings


# ---------------------------------------------------------------------- cell conversion
def parse_numbers(cells: Sequence[str], blank: float | None = None) -> tuple[np.ndarray, BadCells]:
    """Finite floats of ``cells`` ``(n,)`` and the :class:`BadCells` (every bad cell; reasons for the first).

    Chunk by chunk: when no cell of a chunk has a character outside ``0-9 . e E + -`` and blanks,
    the chunk is converted at once; otherwise cell by cell with a reason per bad cell. Bad cells
    hold 0.0 in the returned array. With ``blank`` set, empty cells hold that value and are not bad.
    """
    n = len(cells)
    values = np.zeros(n)
    bad = BadCells(n)
    for start, joined, part in _chunks_of(cells):
        if not _NON_NUMERIC.search(joined):
            try:
                chunk = np.array(part, dtype=float)
            except ValueError:
                pass
            else:
                if (np.abs(chunk) <= MAX_MAGNITUDE).all():  # also False for NaN/inf
                    values[start:start + len(part)] = chunk
                    continue
        _parse_cells(part, start, values, bad, blank)
    return values, bad


def _parse_cells(cells: list[str], start: int, values: np.ndarray, bad: BadCells, blank: float | None) -> None:
    for k, cell in enumerate(cells):
        if _NUMBER.fullmatch(cell):
            v = float(cell)
            if abs(v) <= MAX_MAGNITUDE:
                values[start + k] = v
                continue
        elif blank is not None and not cell.strip():
            values[start + k] = blank
            continue
        bad.add(start + k, _number_reason, cell)


def _number_reason(cell: str) -> str:
    """Why ``cell`` is not a number a log may hold."""
    if _NUMBER.fullmatch(cell):
        if np.isfinite(float(cell)):
            return f"out of range: the magnitude must be at most {MAX_MAGNITUDE:g} (got {_show(cell)})"
        return f"not a finite number (got {_show(cell)})"
    text = cell.strip()
    if not text:
        return "missing value"
    if text.lower().lstrip("+-") in _NON_FINITE:
        return f"NaN/inf is not allowed (got {_show(cell)})"
    return f"not a number (got {_show(cell)})"


def parse_integers(cells: Sequence[str], low: int, high: int, what: str,
                   blank: float | None = None) -> tuple[np.ndarray, BadCells]:
    """Integers of ``cells`` in ``[low, high]`` (``"3"`` or ``"3.0"``) and the :class:`BadCells`."""
    return _integers(cells, lambda v: (v >= low) & (v <= high), f"{what} must be an integer",
                     lambda cell: f"{what} {cell} out of range {low}..{high}", blank)


def _integers(cells: Sequence[str], in_range, not_integer: str, out_of_range,
              blank: float | None = None) -> tuple[np.ndarray, BadCells]:
    """Parse ``cells`` as integers; ``in_range(values)`` marks the allowed ones, the messages name the others."""
    values, bad = parse_numbers(cells, blank)
    integral = np.floor(values) == values
    allowed = in_range(values)
    wrong = np.nonzero(~(integral & allowed) & ~bad.mask)[0]
    bad.add_many(wrong, lambda i: f"{not_integer} (got {_show(cells[i])})" if not integral[i]
                 else out_of_range(cells[i].strip()))
    return _as_int(values), bad


# ---------------------------------------------------------------------- validation
def table_participants(table: LogTable) -> np.ndarray:
    """The participant numbers of a table that parse as non-negative integers (to find its round)."""
    values, bad = parse_numbers(table.columns[PARTICIPANT])
    ok = ~bad.mask & (values >= 0) & (np.floor(values) == values) & (values < 2.0**62)
    return values[ok].astype(np.int64)


def validate(table: LogTable, spec: LogSpec, slots: range, allow_missing: bool = False,
             round_label: str = "the round", assigned: Sequence[float] | np.ndarray | None = None,
             ) -> tuple[DecisionLog | None, list[LogError], list[str]]:
    """Check every row of ``table`` against ``spec`` and the round's participant ``slots``.

    Returns ``(log, errors, warnings)``; ``log`` is None when there is any error. ``errors`` lists
    the first :data:`MAX_ERRORS` bad cells and rows by line (their ``total`` counts all); see the
    module docstring for the rules. Linear in the number of rows (a sort of the keys aside).
    ``assigned (NUM_ACTIONS,)``: the round's fixed randomisation (the MRT's), against which each
    logged ``probability`` is checked; None for a round whose policy sets it participant by participant.
    """
    problems = _Problems()
    lines = table.lines
    good: dict[str, np.ndarray] = {}

    def take(column: str, parsed: tuple[np.ndarray, BadCells]) -> np.ndarray:
        values, bad = parsed
        for i, reason in bad.items():
            problems.add(lines[i], column, reason)
        problems.count += bad.count - len(bad.reasons)
        good[column] = ~bad.mask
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

    if assigned is not None and PROBABILITY in cols:
        _check_assigned(probability, action, good[PROBABILITY] & good[ACTION], np.asarray(assigned, dtype=float),
                        lines, cols[PROBABILITY], round_label, problems)
    keyed = good[PARTICIPANT] & good[DAY]
    order = np.lexsort((day, slot))
    _check_duplicates(slot[order], day[order], lines[order], keyed[order], problems)
    _check_after_disengagement(slot[order], day[order], lines[order], disengaged[order],
                               keyed[order] & good[DISENGAGED][order], problems)
    seen = np.unique(slot[good[PARTICIPANT]])
    missing = np.setdiff1d(np.arange(slots.start, slots.stop), seen).tolist()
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


def _participants(cells: Sequence[str], slots: range, round_label: str) -> tuple[np.ndarray, BadCells]:
    return _integers(cells, lambda v: (v >= slots.start) & (v < slots.stop),
                     "participant must be an integer slot number",
                     lambda cell: (f"unknown participant {cell}: not a slot of {round_label} "
                                   f"(slots {slots.start}..{slots.stop - 1})"))


def _as_int(values: np.ndarray) -> np.ndarray:
    return np.where(np.abs(values) < 2.0**62, values, 0.0).astype(np.int64)


def _probabilities(cells: Sequence[str] | None, n: int) -> tuple[np.ndarray, BadCells]:
    if cells is None:
        return np.full(n, np.nan), BadCells(n)
    values, bad = parse_numbers(cells, blank=np.nan)
    outside = np.nonzero(~bad.mask & ~np.isnan(values) & ((values < 0) | (values > 1)))[0]
    bad.add_many(outside, lambda i: f"probability {cells[i].strip()} outside [0, 1]")
    return values, bad


def _check_assigned(probability: np.ndarray, action: np.ndarray, ok: np.ndarray, assigned: np.ndarray,
                    lines: np.ndarray, cells: Sequence[str], round_label: str, problems: _Problems) -> None:
    """Rows whose logged probability is not the round's randomisation of the action taken (beyond rounding)."""
    rows = np.flatnonzero(ok & ~np.isnan(probability))
    expected = assigned[np.clip(action[rows], 0, assigned.size - 1)]
    wrong = rows[np.abs(probability[rows] - expected) > PROBABILITY_TOLERANCE]
    problems.add_rows(wrong, lines, PROBABILITY,
                      lambda k: (f"probability {cells[k].strip()} is not the randomisation of {round_label}: action "
                                 f"{action[k]} is assigned with probability {assigned[action[k]]:g} (a logged value "
                                 f"may differ by at most {PROBABILITY_TOLERANCE:g}, for rounding); log the probability "
                                 "the app assigned, or leave the cell empty"))


def _flags(cells: Sequence[str] | None, n: int) -> tuple[np.ndarray, BadCells]:
    if cells is None:
        return np.zeros(n, dtype=np.int64), BadCells(n)
    values, bad = parse_integers(cells, 0, 1, "disengaged", blank=0.0)
    bad.reasons = {i: r.replace("out of range 0..1", "must be 0 or 1") for i, r in bad.reasons.items()}
    return values, bad


def _check_duplicates(slot: np.ndarray, day: np.ndarray, lines: np.ndarray, ok: np.ndarray,
                      problems: _Problems) -> None:
    """Rows whose (participant, day) repeats an earlier line; arrays sorted stably by (slot, day)."""
    idx = np.nonzero(ok)[0]
    s, d, ln = slot[idx], day[idx], lines[idx]
    if s.size < 2:
        return
    starts = np.r_[True, (s[1:] != s[:-1]) | (d[1:] != d[:-1])]
    first = np.maximum.accumulate(np.where(starts, np.arange(s.size), 0))
    problems.add_rows(np.nonzero(~starts)[0], ln, DAY,
                      lambda k: f"duplicate (participant {s[k]}, day {d[k]}): also on line {ln[first[k]]}")


def _check_after_disengagement(slot: np.ndarray, day: np.ndarray, lines: np.ndarray, disengaged: np.ndarray,
                               ok: np.ndarray, problems: _Problems) -> None:
    """Rows of a participant on a later day than a row marked ``disengaged = 1``; arrays sorted by (slot, day)."""
    leaving = np.nonzero(ok & disengaged)[0]
    if not leaving.size:
        return
    who, first = np.unique(slot[leaving], return_index=True)  # sorted by day within a slot: its first such row
    leave_day, leave_line = day[leaving[first]], lines[leaving[first]]
    rows = np.nonzero(ok)[0]
    pos = np.minimum(np.searchsorted(who, slot[rows]), who.size - 1)
    later = rows[(who[pos] == slot[rows]) & (day[rows] > leave_day[pos])]
    at = dict(zip(who.tolist(), zip(leave_day.tolist(), leave_line.tolist())))
    problems.add_rows(later, lines, DAY,
                      lambda k: (f"participant {slot[k]} disengaged on day {at[int(slot[k])][0]} (line "
                                 f"{at[int(slot[k])][1]}); no later day may follow (got day {day[k]})"))


def _gap_warnings(log: DecisionLog) -> list[str]:
    out: list[str] = []
    if log.num_rows == 0:
        return out
    starts = np.r_[0, np.nonzero(np.diff(log.slot))[0] + 1]
    ends = np.r_[starts[1:], log.num_rows]
    gapped = [(s, e) for s, e in zip(starts.tolist(), ends.tolist()) if e - s != int(log.day[e - 1]) + 1]
    for s, e in gapped[:MAX_GAP_WARNINGS]:
        days = log.day[s:e]
        gaps = np.setdiff1d(np.arange(days[-1] + 1), days).tolist()
        out.append(f"participant {log.slot[s]}: no rows for day(s) {_ranges(gaps)} (before day {days[-1]})")
    if len(gapped) > MAX_GAP_WARNINGS:
        out.append(f"... and {len(gapped) - MAX_GAP_WARNINGS:,} more participant(s) with days missing")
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


def write_log_rows(out: IO[str], spec: LogSpec, slot: np.ndarray, day: np.ndarray, obs: np.ndarray,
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
    ``unchanged`` (the identical file was already recorded: nothing written), ``checked`` (valid,
    checked only: nothing written) or ``rejected`` (nothing written; see ``errors``). ``errors`` are
    ``(line, column, reason)`` tuples (line and column None for file-level problems), at most
    :data:`MAX_ERRORS` of ``error_count``.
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
