"""A sweep's results on disk: one SQLite file in the sweep folder, written as each task finishes.

``results.sqlite`` holds one row per finished task, keyed by the task's hash
(:func:`.spec.task_key`): its status (``done`` or ``failed`` with the error), its metrics and
per-round means as exact JSON, and - in a separate table, because they differ from run to run -
how long it took, on which worker and with how much memory. Every write is one transaction, so a
sweep killed at any moment loses at most the tasks that were still running, and running it again
skips every task that is done (failed ones are tried again).

The sweep folder also gets its tables as CSV (``analysis.write_tables``): ``tasks.csv`` (one row per
task of the grid), ``summary.csv`` (one row per design × scenario × method × space) and
``per_round.csv``. They are built from the stored numbers in the grid's own order, so they are
identical bit for bit whatever the number of workers, the cluster or the order tasks finished in;
each is written under a unique temporary name and then moved into place.

What is found in a folder is checked before it is used, as the study store checks its file:

* **read-only** (:func:`open_results`: ``bots report``, the dashboard) opens the file with SQLite's
  ``mode=ro`` and never writes into the folder; it checks the file's integrity, its schema (the
  tables, columns and declared types below; no other table, no trigger, no view) and every stored
  row (well-formed JSON of the right shape, finite numbers of a plausible size). Anything else is
  one :class:`DamagedResults` naming the file, what is wrong and what to do;
* **for writing** (:class:`SweepResults`: ``bots sweep``) the folder is locked first
  (:data:`LOCK_NAME`, ``flock``: a second sweep on the same folder is refused while the first
  runs); a damaged or altered file is moved aside (``results.sqlite.damaged-<time>``) and the rows
  that read back valid are copied into a new one, so finished tasks are kept and only the rest run
  again (:attr:`SweepResults.salvage` says what happened);
* an SQLite file that is not a sweep's (a study store, another program's) is refused by both and
  never written to (:class:`ForeignResults`);
* a full disk is named as one (:class:`DiskFull`); what was finished before stays.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import errno
import fcntl
import json
import math
import os
import re
import shutil
import sqlite3
import stat
import tempfile
import urllib.parse
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import cast

from .. import common
from ..config import MAX_CONFIG_BYTES, ConfigError
from ..provenance import engine_fingerprint
from ..storage.audit import schema_problems

DB_NAME = "results.sqlite"
LOCK_NAME = ".bots-sweep.lock"
SIDE_FILES = ("-journal", "-wal", "-shm")
_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS results (
    key TEXT PRIMARY KEY, status TEXT NOT NULL CHECK (status IN ('done', 'failed')), metrics_json TEXT,
    per_round_json TEXT, error TEXT, finished TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS timings (
    key TEXT PRIMARY KEY, seconds REAL, worker TEXT, peak_memory_mb REAL, finished TEXT NOT NULL);
"""
COLUMNS: dict[str, dict[str, str]] = {
    "meta": {"key": "TEXT", "value": "TEXT"},
    "results": {"key": "TEXT", "status": "TEXT", "metrics_json": "TEXT", "per_round_json": "TEXT", "error": "TEXT",
                "finished": "TEXT"},
    "timings": {"key": "TEXT", "seconds": "REAL", "worker": "TEXT", "peak_memory_mb": "REAL", "finished": "TEXT"},
}
META_KEYS = ("sweep_name", "sweep_toml", "engine", "sweep_source", "sweep_base")
METRIC_NAMES = ("study_average_return", "post_mrt_average_return", "late_average_return", "final_round_return",
                "recommended_return", "disengagement_rate")  # = tasks.METRICS (not imported: no torch here)
COUNT_NAMES = ("participants", "duration_days")
MAX_ROWS = 1_000_000  # far more than any sweep writes (the task limit is 20,000 by default)
MAX_METRICS_CHARS = 65_536
MAX_PER_ROUND_CHARS = 4_000_000
MAX_ERROR_CHARS = 65_536
MAX_ABS = 1e12  # no study return comes near this (a day's steps are at most 1e5, a year 365 days)
MAX_TOTAL_CHARS = 512_000_000  # the stored JSON of every kept row together
MAX_ROWID_SCAN = 200_000  # how far a damaged table is searched row by row
_KEY_RE = re.compile(r"^[0-9a-f]{64}$")


class SweepError(ConfigError):
    """A sweep folder that cannot be used as it is; ``problems`` says why and what to do."""


class DamagedResults(SweepError):
    """A results file that is damaged, altered or holds invalid rows."""


class ForeignResults(SweepError):
    """An SQLite (or other) file under the results' name that is not a sweep's results: never written to."""


class FolderLocked(SweepError):
    """Another sweep holds the folder's lock."""


class DiskFull(SweepError):
    """The disk (or quota) holding the folder is full."""


def is_disk_full(exc: BaseException) -> bool:
    """Whether ``exc`` says that the disk or the quota is full (SQLite's SQLITE_FULL, ENOSPC, EDQUOT)."""
    if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return True
    if isinstance(exc, sqlite3.Error):
        return getattr(exc, "sqlite_errorcode", None) == sqlite3.SQLITE_FULL or "disk is full" in str(exc)
    return False


def disk_full(folder: Path, what: str, exc: BaseException) -> DiskFull:
    return DiskFull([f"the disk holding {folder} is full: {what} could not be written ({exc}); free some space and "
                     "run the same command again (what was finished before is kept)"])


def _short(exc: BaseException | str) -> str:
    return " ".join(str(exc).split())[:200] or type(exc).__name__


def write_atomic(path: str | Path, write: Callable, binary: bool = False) -> Path:
    """Write ``path`` through ``write(file)`` into a unique temporary file beside it, then move it into place.

    :func:`bots_engine.common.write_atomic`: nothing is left behind if the write fails; a full disk is
    a :class:`DiskFull` naming the file.
    """
    path = Path(path)
    return common.write_atomic(path, write, binary=binary,
                               on_error=lambda exc: disk_full(path.parent, path.name, exc) if is_disk_full(exc) else None)


# ----------------------------------------------------------------------------- reading a file safely
def _ro_uri(path: Path) -> str:
    return "file:" + urllib.parse.quote(str(path.resolve())) + "?mode=ro"


@dataclass
class Inspection:
    """What a results file is: ``empty``, ``ours`` (usable), ``damaged`` (``problems``) or ``foreign``."""

    kind: str
    problems: list[str] = field(default_factory=list)
    tables: list[str] = field(default_factory=list)


def check_schema(c: sqlite3.Connection) -> list[str]:
    """Problems with the tables, columns, declared types, triggers and views (empty when they are the store's).

    The same check as the study store's (:func:`bots_engine.storage.audit.schema_problems`).
    """
    return schema_problems(c, COLUMNS)


def _inspect(c: sqlite3.Connection) -> Inspection:
    try:
        objects = c.execute("SELECT type, name FROM sqlite_master").fetchall()
    except sqlite3.DatabaseError as exc:
        return Inspection("damaged", [f"SQLite cannot read it ({_short(exc)})"])
    tables = sorted(n for k, n in objects if k == "table" and not str(n).startswith("sqlite_"))
    if not objects:
        return Inspection("empty")
    if "results" not in tables:
        return Inspection("foreign", tables=tables)
    problems = []
    try:
        found = [r[0] for r in c.execute("PRAGMA quick_check(5)")]
        if found != ["ok"]:
            problems.append("SQLite's integrity check fails (" + _short("; ".join(str(f) for f in found)) + ")")
    except sqlite3.DatabaseError as exc:
        problems.append(f"SQLite's integrity check fails ({_short(exc)})")
    try:
        problems += check_schema(c)
    except sqlite3.DatabaseError as exc:
        problems.append(f"its schema cannot be read ({_short(exc)})")
    return Inspection("damaged" if problems else "ours", problems, tables)


def _header_ok(path: Path) -> bool | None:
    """True for an SQLite file, False for something else, None for an empty file."""
    with open(path, "rb") as f:
        head = f.read(16)
    return None if not head else head == b"SQLite format 3\x00"


def _foreign(path: Path, tables: list[str]) -> ForeignResults:
    study = {"study", "events", "rounds"} <= set(tables)
    what = "a bots study store" if study else "another program's SQLite file"
    return ForeignResults([f"{path} is not a sweep's results file: it is {what} (tables {tables[:8]}); bots sweep and "
                           "bots report leave it untouched - move it out of the folder, or use another folder"])


def _check_number(name: str, value, lo: float = -MAX_ABS, hi: float = MAX_ABS, nan: bool = False) -> str | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return f"{name} is {type(value).__name__}, not a number"
    if math.isnan(value):
        return None if nan else f"{name} is NaN"
    if math.isinf(value):
        return f"{name} is infinite"
    if not lo <= value <= hi:
        return f"{name} = {value:.6g} is outside {lo:g}..{hi:g}"
    return None


def _constant(name: str) -> float:
    if name == "NaN":
        return float("nan")  # a metric without data (the post-MRT mean of a one-round study): checked per field
    raise ValueError(f"{name} is not a finite number")


def _loads(text: str):
    return json.loads(text, parse_constant=_constant)


def parse_row(key, status, metrics, per_round, error, finished) -> tuple[dict | None, str | None]:
    """``(row, None)`` for a well-formed stored row, ``(None, problem)`` for anything else (never raises)."""
    if not isinstance(key, str) or not _KEY_RE.match(key):
        return None, f"a row whose key {str(key)[:20]!r} is not a task key"
    where = f"task {key[:12]}"
    if status not in ("done", "failed"):
        return None, f"{where}: status {str(status)[:20]!r} is neither done nor failed"
    if not isinstance(finished, str) or len(finished) > 40:
        return None, f"{where}: its finish time is not a time"
    if status == "failed":
        if not isinstance(error, str):
            return None, f"{where}: a failed task without its error"
        return {"status": "failed", "metrics": None, "per_round": None, "error": error, "finished": finished}, None
    if not isinstance(metrics, str) or not isinstance(per_round, str):
        return None, f"{where}: its metrics are missing, too large or not text"
    try:
        m = _loads(metrics)
        p = _loads(per_round)
    except (ValueError, RecursionError) as exc:
        return None, f"{where}: its stored JSON cannot be read ({_short(exc)[:80]})"
    if not isinstance(m, dict) or set(m) != {*METRIC_NAMES, *COUNT_NAMES}:
        return None, f"{where}: its metrics are not the metrics a task stores"
    for name in METRIC_NAMES:
        problem = _check_number(name, m[name], nan=name == "post_mrt_average_return")
        if problem:
            return None, f"{where}: {problem}"
    for name in COUNT_NAMES:
        if isinstance(m[name], bool) or not isinstance(m[name], int) or not 0 <= m[name] <= 10**9:
            return None, f"{where}: {name} is not a count"
    if not isinstance(p, list) or not 1 <= len(p) <= 100_000:
        return None, f"{where}: its per-round means are not a list of numbers"
    for r, v in enumerate(p):
        problem = _check_number(f"the mean return of round {r}", v)
        if problem:
            return None, f"{where}: {problem}"
    return {"status": "done", "metrics": m, "per_round": [float(v) for v in p], "error": None,
            "finished": finished}, None


_ROW_SQL = (f"SELECT substr(key, 1, 100), substr(status, 1, 20), "
            f"CASE WHEN typeof(metrics_json) = 'text' AND length(metrics_json) <= {MAX_METRICS_CHARS} THEN metrics_json "
            f"END, CASE WHEN typeof(per_round_json) = 'text' AND length(per_round_json) <= {MAX_PER_ROUND_CHARS} THEN "
            f"per_round_json END, CASE WHEN typeof(error) = 'text' THEN substr(error, 1, {MAX_ERROR_CHARS}) END, "
            f"CASE WHEN typeof(finished) = 'text' THEN substr(finished, 1, 100) END FROM results")


def read_rows(c: sqlite3.Connection) -> tuple[dict[str, dict], list[str]]:
    """Every well-formed stored row and a problem for each other one; a damaged table is read row by row."""
    rows: dict[str, dict] = {}
    problems: list[str] = []
    kept = [0]

    def take(raw) -> None:
        row, problem = parse_row(*raw)
        if problem:
            problems.append(problem)
        elif kept[0] > MAX_TOTAL_CHARS:
            if not problems or not problems[-1].startswith("more stored results than"):
                problems.append(f"more stored results than any sweep writes (over {MAX_TOTAL_CHARS:,} characters)")
        else:
            kept[0] += len(raw[2] or "") + len(raw[3] or "") + len(raw[4] or "")
            rows[raw[0]] = cast(dict, row)  # parse_row gives a row wherever it gives no problem

    try:
        n = c.execute("SELECT COUNT(*) FROM results").fetchone()[0]
        if n > MAX_ROWS:
            return {}, [f"it holds {n:,} results, more than any sweep writes ({MAX_ROWS:,})"]
        for raw in c.execute(_ROW_SQL):
            take(raw)
        return rows, problems
    except sqlite3.DatabaseError as exc:
        rows, problems = {}, [f"the results table cannot be read in one piece ({_short(exc)}); read row by row"]
    try:
        top = c.execute("SELECT max(rowid) FROM results").fetchone()[0] or 0
    except sqlite3.DatabaseError:
        top = MAX_ROWID_SCAN
    for rowid in range(1, min(int(top), MAX_ROWID_SCAN) + 1):
        try:
            raw = c.execute(_ROW_SQL + " WHERE rowid = ?", (rowid,)).fetchone()
        except sqlite3.DatabaseError:
            continue
        if raw is not None:
            take(raw)
    return rows, problems


def read_meta(c: sqlite3.Connection) -> tuple[dict[str, str], list[str]]:
    out, problems = {}, []
    try:
        for key, kind, value in c.execute(
                f"SELECT substr(key, 1, 100), typeof(value), CASE WHEN length(value) <= "
                f"{MAX_CONFIG_BYTES} THEN value END FROM meta"):
            if key in META_KEYS:
                if kind != "text" or value is None:
                    problems.append(f"its stored {key} is {'too large' if value is None else kind}, not text")
                else:
                    out[key] = value
    except sqlite3.DatabaseError as exc:
        problems.append(f"its meta table cannot be read ({_short(exc)})")
    return out, problems


class _Unreadable(Exception):
    """SQLite cannot open or read the file at all."""


def _open_ro(path: Path) -> tuple[sqlite3.Connection, tempfile.TemporaryDirectory | None]:
    """A read-only connection to ``path`` (``mode=ro``) or, where that cannot read it, to a private copy's.

    A hot journal (a write killed half-way) must be rolled back before the file can be read, and a
    truncated file is readable only up to where it ends: both are done on a copy in a temporary
    folder (returned, to clean up), so that the sweep folder is never written to.
    """
    first: sqlite3.DatabaseError | None
    try:
        conn = sqlite3.connect(_ro_uri(path), uri=True, timeout=10.0, isolation_level=None)
        conn.execute("PRAGMA query_only = 1")
        conn.execute("SELECT COUNT(*) FROM sqlite_master").fetchone()
        return conn, None
    except sqlite3.OperationalError as exc:
        if "readonly" not in str(exc) and "unable to open" not in str(exc):
            first = exc
        else:
            first = None
    except sqlite3.DatabaseError as exc:
        first = exc
    size = path.stat().st_size
    with open(path, "rb") as f:
        header = f.read(100)
    page = int.from_bytes(header[16:18], "big") if len(header) >= 100 else 0
    page = 65536 if page == 1 else page
    declared = page * int.from_bytes(header[28:32], "big") if len(header) >= 100 else 0
    if first is not None and not (size < declared <= 64 * size + 1_048_576):
        raise _Unreadable(f"SQLite cannot read it ({_short(first)})")
    tmpdir = tempfile.TemporaryDirectory(prefix="bots-sweep-read-")
    copy = Path(tmpdir.name) / DB_NAME
    try:
        shutil.copyfile(path, copy)
        if first is None:
            for suffix in SIDE_FILES:
                side = path.with_name(DB_NAME + suffix)
                if side.is_file():
                    shutil.copyfile(side, copy.with_name(DB_NAME + suffix))
        else:  # truncated: what is left, padded to the size its header gives, is readable up to where it ended
            with open(copy, "r+b") as f:
                f.truncate(declared)
        conn = sqlite3.connect(copy, timeout=10.0, isolation_level=None)
        conn.execute("SELECT COUNT(*) FROM sqlite_master").fetchone()
        conn.execute("PRAGMA query_only = 1")
        return conn, tmpdir
    except (sqlite3.DatabaseError, OSError) as exc:
        tmpdir.cleanup()
        raise _Unreadable(f"SQLite cannot read it ({_short(first or exc)})") from None


# ----------------------------------------------------------------------------- the folder lock
@contextlib.contextmanager
def folder_lock(folder: str | Path) -> Iterator[Path]:
    """Hold the folder's lock (``flock`` on :data:`LOCK_NAME`) or raise :class:`FolderLocked` at once."""
    folder = Path(folder)
    fd = _lock(folder)
    try:
        yield folder / LOCK_NAME
    finally:
        os.close(fd)


def _lock(folder: Path) -> int:
    path = folder / LOCK_NAME
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
    except OSError as exc:
        if is_disk_full(exc):
            raise disk_full(folder, LOCK_NAME, exc) from None
        raise SweepError([f"{path}: the sweep folder's lock file cannot be opened ({_short(exc)}); remove whatever is "
                          "there (a link, a folder) and run again"]) from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        try:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
        except OSError:
            holder = ""
        os.close(fd)
        who = f" (process {holder})" if holder.isdigit() else ""
        raise FolderLocked([f"{folder}: another sweep is running in this folder{who}; wait for it to finish or stop "
                            "it - two sweeps on one folder would run every task twice"]) from None
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode("ascii"), 0)
    except OSError:
        pass  # the pid is only shown to a second sweep; the lock holds without it
    return fd


# ----------------------------------------------------------------------------- the store
@dataclass
class Salvage:
    """What opening a damaged or altered folder did: the file moved aside, the rows kept and why."""

    moved_to: Path
    kept: int
    problems: list[str]

    @property
    def message(self) -> str:
        more = f" (and {len(self.problems) - 3} more)" if len(self.problems) > 3 else ""
        return (f"the results file was damaged or altered ({'; '.join(self.problems[:3])}{more}); it is kept as "
                f"{self.moved_to}, and the {self.kept} finished task(s) that read back valid were copied into a new "
                f"{DB_NAME} - the rest run again")


class SweepResults:
    """The results table of one sweep folder.

    ``SweepResults(folder)`` is for writing (``bots sweep``): it creates the folder and the file,
    takes the folder's lock, and moves a damaged file aside keeping its valid rows
    (:attr:`salvage`). ``check(key, row)`` (optional) is asked about every stored row that reads
    back well-formed and returns a problem or None: rows it refuses count as damage too.
    ``SweepResults(folder, read_only=True)`` (what :func:`open_results` returns) only reads.
    """

    def __init__(self, folder: str | Path, read_only: bool = False,
                 check: Callable[[str, dict], str | None] | None = None):
        self.folder = Path(folder)
        self.path = self.folder / DB_NAME
        self.read_only = read_only
        self.check = check
        self.salvage: Salvage | None = None
        self._kept: tuple[dict, dict, dict] | None = None
        self._snapshot: tuple[dict, dict] | None = None
        self._lock_fd: int | None = None
        self._tmpdir: tempfile.TemporaryDirectory | None = None
        self.conn: sqlite3.Connection | None = None
        if read_only:
            self._open_read()
        else:
            self._open_write()

    # ------------------------------------------------------------------ opening
    def _regular(self) -> bool:
        try:
            st = os.stat(self.path)
        except (FileNotFoundError, NotADirectoryError):
            return False
        except (OSError, ValueError) as exc:
            raise SweepError([f"{self.path} cannot be read ({_short(exc)})"]) from None
        if not stat.S_ISREG(st.st_mode):
            raise ForeignResults([f"{self.path} is not a regular file (a folder, a device, a pipe or a link to one); "
                                  "move it out of the sweep folder"])
        return True

    def _open_read(self) -> None:
        if not self._regular():
            raise FileNotFoundError(f"{self.folder}: no sweep results here (no {DB_NAME}); run `bots sweep SWEEP.toml "
                                    f"--out {self.folder}` first")
        try:
            header = _header_ok(self.path)
        except OSError as exc:
            raise SweepError([f"{self.path} cannot be read ({_short(exc)})"]) from None
        if header is None:
            raise SweepError([f"{self.path} is empty: it holds no sweep results; run `bots sweep SWEEP.toml --out "
                              f"{self.folder}` (it starts the file afresh)"])
        if header is False:
            raise self._damaged(["it is not an SQLite file (its first bytes are not SQLite's)"], 0)
        try:
            self.conn, self._tmpdir = _open_ro(self.path)
        except _Unreadable as exc:
            raise self._damaged([str(exc)], 0) from None
        found = _inspect(self.conn)
        if found.kind == "foreign":
            self.close()
            raise _foreign(self.path, found.tables)
        if found.kind == "empty":
            self.close()
            raise SweepError([f"{self.path} holds no sweep results (an SQLite file without tables); run `bots sweep "
                              f"SWEEP.toml --out {self.folder}`"])
        rows, row_problems = read_rows(self.conn)
        meta, meta_problems = read_meta(self.conn)
        problems = found.problems + meta_problems + row_problems + self._checked(rows)
        if problems:
            self.close()
            raise self._damaged(problems, len(rows))
        self._snapshot = (rows, meta)  # what was checked is what is read

    def _checked(self, rows: dict[str, dict]) -> list[str]:
        if self.check is None:
            return []
        problems = []
        for key in list(rows):
            problem = self.check(key, rows[key])
            if problem:
                problems.append(problem)
                del rows[key]
        return problems

    def _damaged(self, problems: list[str], kept: int) -> DamagedResults:
        more = f" (and {len(problems) - 3} more)" if len(problems) > 3 else ""
        return DamagedResults([f"{self.path} is damaged or has been altered: {'; '.join(problems[:3])}{more}. Running "
                               f"`bots sweep SWEEP.toml --out {self.folder}` again moves it aside, keeps the {kept} "
                               "finished task(s) that read back valid and runs the rest"])

    def _open_write(self) -> None:
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            if is_disk_full(exc):
                raise disk_full(self.folder, "the sweep folder", exc) from None
            raise
        self._lock_fd = _lock(self.folder)
        try:
            fresh = True
            if self._regular():
                fresh = self._prepare_existing()
            self._connect_rw(fresh)
        except BaseException:
            self.close()
            raise

    def _prepare_existing(self) -> bool:
        """Check the file that is there; move a damaged one aside, keeping its valid rows. True: start afresh."""
        header = _header_ok(self.path)
        if header is None:
            return True
        kept: tuple[dict, dict, dict] = ({}, {}, {})
        if header is False:
            problems = ["it is not an SQLite file (its first bytes are not SQLite's)"]
        else:
            try:
                conn, tmpdir = _open_ro(self.path)
            except _Unreadable as exc:
                conn, tmpdir, problems = None, None, [str(exc)]
            if conn is not None:
                try:
                    found = _inspect(conn)
                    if found.kind == "foreign":
                        raise _foreign(self.path, found.tables)
                    if found.kind == "empty":
                        return True
                    rows, row_problems = read_rows(conn)
                    meta, _ = read_meta(conn)
                    problems = found.problems + row_problems + self._checked(rows)
                    if not problems:
                        return False
                    kept = (rows, meta, _read_timings(conn, rows))
                finally:
                    conn.close()
                    if tmpdir is not None:
                        tmpdir.cleanup()
        aside = self._move_aside()
        self.salvage = Salvage(aside, len(kept[0]), problems)
        self._kept = kept
        return True

    def _move_aside(self) -> Path:
        stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%SZ")
        aside = self.path.with_name(f"{DB_NAME}.damaged-{stamp}")
        n = 1
        while aside.exists() or any(aside.with_name(aside.name + s).exists() for s in SIDE_FILES):
            n += 1
            aside = self.path.with_name(f"{DB_NAME}.damaged-{stamp}-{n}")
        os.replace(self.path, aside)
        for suffix in SIDE_FILES:  # a journal must never meet a new file of the same name
            side = self.path.with_name(DB_NAME + suffix)
            if side.exists() or side.is_symlink():
                os.replace(side, aside.with_name(aside.name + suffix))
        return aside

    def _connect_rw(self, fresh: bool) -> None:
        try:
            self.conn = sqlite3.connect(self.path, timeout=30.0, isolation_level=None)
            self.conn.execute("PRAGMA synchronous = FULL")
            if fresh:
                with self.conn:
                    self.conn.execute("BEGIN IMMEDIATE")
                    for statement in _SCHEMA.split(";"):
                        if statement.strip():
                            self.conn.execute(statement)
                    if self._kept:
                        self._copy_in(*self._kept)
                        self._kept = None
            else:
                problems = check_schema(self.conn)  # again, now that a pending journal has been rolled back
                if problems:
                    raise self._damaged(problems, 0)
        except sqlite3.Error as exc:
            if is_disk_full(exc):
                raise disk_full(self.folder, DB_NAME, exc) from None
            raise SweepError([f"{self.path} cannot be opened for writing ({_short(exc)})"]) from None

    def _copy_in(self, rows: dict, meta: dict, timings: dict) -> None:
        for key, value in meta.items():
            self._open_conn.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (key, value))
        for key, row in rows.items():
            self._open_conn.execute("INSERT OR REPLACE INTO results VALUES (?, ?, ?, ?, ?, ?)",
                              (key, row["status"], None if row["metrics"] is None else
                               json.dumps(row["metrics"], allow_nan=True),
                               None if row["per_round"] is None else json.dumps(row["per_round"], allow_nan=True),
                               row["error"], row["finished"]))
        for key, t in timings.items():
            self._open_conn.execute("INSERT OR REPLACE INTO timings VALUES (?, ?, ?, ?, ?)", (key, *t))

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
            self.conn = None
        if self._tmpdir is not None:
            self._tmpdir.cleanup()
            self._tmpdir = None
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def __enter__(self) -> SweepResults:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def _open_conn(self) -> sqlite3.Connection:
        """``conn``, typed as open: the reads and writes below run on a store that is open."""
        return cast(sqlite3.Connection, self.conn)

    # ------------------------------------------------------------------ writes (one transaction each)
    @contextlib.contextmanager
    def _writing(self) -> Iterator[None]:
        if self.read_only:
            raise SweepError([f"{self.path}: opened read-only"])
        try:
            with self._open_conn:
                self._open_conn.execute("BEGIN IMMEDIATE")
                yield
        except sqlite3.Error as exc:
            if is_disk_full(exc):
                raise disk_full(self.folder, DB_NAME, exc) from None
            raise SweepError([f"{self.path} could not be written ({_short(exc)})"]) from None

    def save_sweep(self, name: str, text: str, source: str = "", base: str = "") -> None:
        """Keep the sweep file (its text, where it was and the folder its presets are looked up in)."""
        with self._writing():
            for key, value in (("sweep_name", name), ("sweep_toml", text), ("engine", engine_fingerprint()),
                               ("sweep_source", source), ("sweep_base", base)):
                self._open_conn.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (key, value))

    def record(self, key: str, outcome: dict | None, error: str | None = None) -> None:
        """Store a finished task: ``outcome`` from :func:`.tasks.run_task`, or the ``error`` it raised."""
        now = common.utc_now()
        with self._writing():
            if outcome is None:
                self._open_conn.execute("INSERT OR REPLACE INTO results VALUES (?, 'failed', NULL, NULL, ?, ?)",
                                  (key, str(error or "failed")[:MAX_ERROR_CHARS], now))
                return
            self._open_conn.execute("INSERT OR REPLACE INTO results VALUES (?, 'done', ?, ?, NULL, ?)",
                              (key, json.dumps(outcome["metrics"], allow_nan=True),
                               json.dumps(outcome["per_round"], allow_nan=True), now))
            self._open_conn.execute("INSERT OR REPLACE INTO timings VALUES (?, ?, ?, ?, ?)",
                              (key, outcome.get("seconds"), outcome.get("worker"), outcome.get("peak_memory_mb"), now))

    # ------------------------------------------------------------------ reads
    def read(self) -> tuple[dict[str, dict], list[str]]:
        """``(rows, problems)``: every stored row that reads back valid, and what is wrong with the others."""
        if self._snapshot is not None:
            return dict(self._snapshot[0]), []
        rows, problems = read_rows(self._open_conn)
        return rows, problems + self._checked(rows)

    def done_keys(self) -> set[str]:
        return {k for k, r in self.rows().items() if r["status"] == "done"}

    def rows(self) -> dict[str, dict]:
        """Every valid stored task: ``{key: {"status", "metrics", "per_round", "error", "finished"}}``."""
        return self.read()[0]

    def timings(self) -> dict[str, dict]:
        return {k: {"seconds": s, "worker": w, "peak_memory_mb": m, "finished": f}
                for k, (s, w, m, f) in _read_timings(self._open_conn, None).items()}

    def meta(self) -> dict[str, str]:
        return dict(self._snapshot[1]) if self._snapshot is not None else read_meta(self._open_conn)[0]


def _read_timings(c: sqlite3.Connection, keys: dict | None) -> dict[str, tuple]:
    out = {}
    try:
        for key, s, w, m, f in c.execute("SELECT substr(key, 1, 100), seconds, substr(worker, 1, 200), peak_memory_mb, "
                                         "substr(finished, 1, 100) FROM timings"):
            if keys is not None and key not in keys:
                continue
            ok = all(v is None or (isinstance(v, (int, float)) and math.isfinite(v)) for v in (s, m))
            if ok and isinstance(f, str):
                out[key] = (s, w if isinstance(w, str) else None, m, f)
    except sqlite3.DatabaseError:
        pass  # timings are not results: a damaged table loses only them
    return out


def open_results(folder: str | Path, check: Callable[[str, dict], str | None] | None = None) -> SweepResults:
    """The results of an existing sweep folder, read-only and checked (the folder is never written to).

    ``FileNotFoundError`` naming the folder when there are none; :class:`DamagedResults`,
    :class:`ForeignResults` or :class:`SweepError` (each a ``ConfigError``) naming the file, what is
    wrong and what to do otherwise.
    """
    return SweepResults(folder, read_only=True, check=check)
