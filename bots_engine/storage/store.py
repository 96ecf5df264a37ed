"""The durable study store: one SQLite file per real study (stdlib :mod:`sqlite3`).

Between rounds of a real study weeks pass, so everything the engine knows about a study lives in
this file: the configuration, every round's proposal, the per-slot assignments, every decision-log
row with the file it came from (the original bytes too), per-participant returns and the
:meth:`Study.state_dict` snapshot after each ``tell`` (so :meth:`Study.from_state_dict` resumes a
study exactly), plus an append-only event log.

Rules:

* **Schema** ``SCHEMA_VERSION = 5`` (2 added the audit chain, 3 the ``amendments`` table, 4 the
  events' actor, 5 the ``members`` table: roles per study, :mod:`.access`), kept
  in the ``meta`` table (``schema_version``, ``application``) and in ``PRAGMA user_version``;
  ``PRAGMA application_id`` is :data:`APPLICATION_ID`. A file that is missing, not SQLite, SQLite
  but not a study store, a store written with a newer schema, or one whose tables, columns, column
  types, indexes, triggers or views are not exactly the store's (:func:`.audit.check_schema`)
  raises :class:`StoreError` naming the file and the problem - never a traceback.
* **Migration is a command of its own.** No ordinary write upgrades a file: a store at an older
  schema version (schema 1, before the audit chain; schema 2, before amendments) is read -
  ``status`` says whether its chain verifies, or for schema 1 that it cannot - but every write
  is refused with a message saying to run ``bots study migrate --db FILE``. That command
  (:meth:`StudyStore.migrate_schema`, :func:`.migration.migrate`) checks the file first and
  refuses one whose data do not hold together, then upgrades it in one transaction and appends
  a ``migrate`` event (from version, to version) to the audit chain.
* **Audit trail.** Every event carries a hash of what it wrote and a hash chained to the event
  before it (:mod:`.audit`). Opening a store checks the chain's links; a store whose chain is
  broken can still be read (``status`` says it is not verified) but is never written to.
  ``bots study verify`` recomputes every content hash and names the first broken link.
* **A full disk** (SQLite's ``database or disk is full``, ``ENOSPC`` / ``EDQUOT`` / ``EFBIG``) is
  one message - "the disk is full", naming the file - and, being a failed transaction, leaves the
  store exactly as it was; never "the study store is damaged" (:func:`disk_full`).
* **One transaction per write.** Every public write method runs inside one
  ``BEGIN IMMEDIATE ... COMMIT`` (:meth:`StudyStore.transaction`); any exception rolls it back, so
  a crash or error mid-write leaves the store exactly as it was. ``BEGIN IMMEDIATE`` also
  serialises two processes writing at once (the second waits up to ``busy_timeout``).
* **Journaling:** SQLite's rollback journal (``journal_mode=DELETE``) with ``synchronous=FULL``,
  not WAL: the store stays a single self-contained file (no ``-wal``/``-shm`` side files to lose
  when it is copied, mailed or backed up alone), it works on network shares (WAL needs shared
  memory on one host and is unsafe over NFS/SMB), and a committed write survives power loss. A
  write killed in its commit leaves a *hot journal*; every open - reads included - has write
  access so that SQLite rolls the interrupted write back (the store is exactly as before it), and
  the store says so (:attr:`StudyStore.recovered`). A read-only file with a hot journal is refused
  with a message saying why.
* **Creation** writes the new store under a temporary name next to it and renames it into place
  when complete, so a killed ``bots study new`` leaves nothing that blocks trying again.
* **Tables** (one row per ...): ``study`` (the study: config JSON + TOML, seed, name, created,
  package version), ``rounds`` (round: phase, status ``proposed|recorded``, proposal JSON with
  values / beta / sigma / prior / trust region / GP snapshot, timestamps), ``priors`` (distinct
  prior, content-addressed id), ``assignments`` (participant slot: round, phase, beta and sigma per
  action, parameter values, prior id), ``sources`` (ingested log file: name, sha256, bytes,
  ``active`` = 0 once replaced), ``observations`` (decision-log row: slot, day, features JSON,
  action, probability, reward, disengaged flag, source, CSV line), ``returns`` (participant: return,
  days logged), ``snapshots`` (round: study state after its ``tell``), ``events`` (audit log),
  ``amendments`` (an adopted change of the remaining rounds: the configuration from a round on, what
  changed and why, the evidence, who adopted it).
* **Amendments.** Between rounds the designer may adopt a new remaining schedule or method (after
  re-planning on the data so far). Nothing is rewritten: the ``study`` row keeps the configuration
  the study was created with, an ``amendments`` row holds the new one from the next round on, and
  an ``adopt`` event (its ``source_id`` is the amendment's id) puts it in the audit chain.
  :meth:`StudyStore.study` gives the configuration in force (``config``) and the one each round ran
  under (:meth:`StudyRow.config_at`).
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import sqlite3
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

from ..common import utc_now
from ..config import ConfigError, StudyConfig
from ..policy.thompson import GaussianPrior
from ..provenance import package_version
from ..study.core import RoundProposal
from . import audit
from .codec import dumps, prior_id, proposal_from_dict, proposal_to_dict
from .identity import ACTOR_ENV, MAX_ACTOR, actor_problem, current_actor, current_person  # noqa: F401 - re-exported

SCHEMA_VERSION = 5
HEAD_LOG_ENV = "BOTS_AUDIT_HEAD_LOG"  # an append-only log of every head the study files have had (optional)
APPLICATION = "bots-study-store"
APPLICATION_ID = 0x424F5453  # "BOTS"
STATUS_PROPOSED, STATUS_RECORDED = "proposed", "recorded"

_AMENDMENTS = """CREATE TABLE amendments (
    amendment_id INTEGER PRIMARY KEY, from_round INTEGER NOT NULL, config_json TEXT NOT NULL, config_toml TEXT NOT NULL,
    change TEXT NOT NULL, reason TEXT NOT NULL, evidence_json TEXT, adopted_by TEXT NOT NULL, created TEXT NOT NULL)"""

# schema 5: who may do what in the study, one row per change (the last row of a person holds their role now)
ROLES = ("owner", "designer", "coordinator", "viewer")
REMOVED = "removed"
_MEMBERS = f"""CREATE TABLE members (
    member_id INTEGER PRIMARY KEY, person TEXT NOT NULL, name TEXT NOT NULL,
    role TEXT NOT NULL CHECK (role IN ({", ".join(repr(r) for r in (*ROLES, REMOVED))})),
    set_by TEXT NOT NULL, created TEXT NOT NULL)"""

_SCHEMA = f"""
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE study (
    id INTEGER PRIMARY KEY CHECK (id = 1), name TEXT NOT NULL, seed INTEGER NOT NULL,
    repetition INTEGER NOT NULL, config_json TEXT NOT NULL, config_toml TEXT NOT NULL, source_toml TEXT,
    created TEXT NOT NULL, package_version TEXT NOT NULL);
CREATE TABLE priors (prior_id TEXT PRIMARY KEY, prior_json TEXT NOT NULL);
CREATE TABLE rounds (
    round_index INTEGER PRIMARY KEY, phase TEXT NOT NULL, size INTEGER NOT NULL, first_slot INTEGER NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('{STATUS_PROPOSED}', '{STATUS_RECORDED}')),
    prior_id TEXT NOT NULL REFERENCES priors (prior_id), proposal_json TEXT NOT NULL,
    created TEXT NOT NULL, recorded TEXT);
CREATE TABLE assignments (
    slot INTEGER PRIMARY KEY, round_index INTEGER NOT NULL REFERENCES rounds (round_index), phase TEXT NOT NULL,
    beta_0 REAL NOT NULL, beta_1 REAL NOT NULL, beta_2 REAL NOT NULL, beta_3 REAL NOT NULL,
    sigma_0 REAL NOT NULL, sigma_1 REAL NOT NULL, sigma_2 REAL NOT NULL, sigma_3 REAL NOT NULL,
    values_json TEXT, prior_id TEXT NOT NULL REFERENCES priors (prior_id));
CREATE TABLE sources (
    source_id INTEGER PRIMARY KEY, round_index INTEGER NOT NULL REFERENCES rounds (round_index),
    file_name TEXT NOT NULL, sha256 TEXT NOT NULL, size_bytes INTEGER NOT NULL, rows INTEGER NOT NULL,
    content BLOB NOT NULL, recorded TEXT NOT NULL, active INTEGER NOT NULL CHECK (active IN (0, 1)));
CREATE TABLE observations (
    slot INTEGER NOT NULL, day INTEGER NOT NULL, round_index INTEGER NOT NULL REFERENCES rounds (round_index),
    features_json TEXT NOT NULL, action INTEGER NOT NULL, probability REAL, reward REAL NOT NULL,
    disengaged INTEGER NOT NULL CHECK (disengaged IN (0, 1)),
    source_id INTEGER NOT NULL REFERENCES sources (source_id), line INTEGER NOT NULL,
    PRIMARY KEY (slot, day));
CREATE INDEX observations_round ON observations (round_index);
CREATE TABLE returns (
    slot INTEGER PRIMARY KEY, round_index INTEGER NOT NULL REFERENCES rounds (round_index),
    return_value REAL NOT NULL, days_logged INTEGER NOT NULL, disengaged INTEGER NOT NULL,
    source_id INTEGER NOT NULL REFERENCES sources (source_id));
CREATE TABLE snapshots (
    round_index INTEGER PRIMARY KEY REFERENCES rounds (round_index), state_json TEXT NOT NULL, created TEXT NOT NULL);
CREATE TABLE events (
    event_id INTEGER PRIMARY KEY, time TEXT NOT NULL, kind TEXT NOT NULL, round_index INTEGER, message TEXT NOT NULL,
    source_id INTEGER, content_hash TEXT, source_hash TEXT, chain_hash TEXT, actor TEXT);
{_AMENDMENTS};
{_MEMBERS}
"""


# who made an event: the person acting now (see .identity; `bots study --as NAME`, $BOTS_ACTOR, sign-in)



class StoreError(Exception):
    """A study store cannot be opened or used; the message names the file and the problem."""


@dataclass(frozen=True)
class Amendment:
    """One adopted change of the study's remaining rounds (``amendments`` row, schema 3).

    ``config`` is the study's whole configuration from round ``from_round`` on; ``change`` says in
    words what changed, ``reason`` why (the designer's words), ``evidence`` what it was judged on
    (e.g. the re-plan's comparison), ``adopted_by`` who adopted it.
    """

    amendment_id: int
    from_round: int
    config: StudyConfig
    config_toml: str
    change: str
    reason: str
    evidence: dict | None
    adopted_by: str
    created: str


@dataclass(frozen=True)
class StudyRow:
    """The ``study`` table's one row, with the amendments adopted since.

    ``config`` is the configuration in force now - the last amendment's, else the one the study
    was created with (``created_config``); :meth:`config_at` gives the one a given round ran under.
    """

    name: str
    seed: int
    repetition: int
    config: StudyConfig
    config_toml: str
    source_toml: str | None
    created: str
    package_version: str
    created_config: StudyConfig | None = None
    amendments: tuple[Amendment, ...] = ()

    def config_at(self, round_index: int) -> StudyConfig:
        """The configuration round ``round_index`` is (or was) proposed under."""
        for a in reversed(self.amendments):
            if a.from_round <= round_index:
                return a.config
        return self.created_config or self.config


@dataclass(frozen=True)
class RoundRow:
    """One ``rounds`` row (the proposal itself is loaded on demand by :meth:`StudyStore.proposal`)."""

    round_index: int
    phase: str
    size: int
    first_slot: int
    status: str
    prior_id: str
    created: str
    recorded: str | None

    @property
    def slots(self) -> range:
        return range(self.first_slot, self.first_slot + self.size)


@dataclass(frozen=True)
class SourceRow:
    """One ingested log file (``sources`` row, without its bytes)."""

    source_id: int
    round_index: int
    file_name: str
    sha256: str
    size_bytes: int
    rows: int
    recorded: str
    active: bool


@dataclass(frozen=True)
class RecordedRound:
    """Everything :meth:`StudyStore.record_round` writes for one round, ready for SQL.

    ``observations``: tuples ``(slot, day, features_json, action, probability|None, reward,
    disengaged, line)``; ``returns``: tuples ``(slot, return, days_logged, disengaged)``;
    ``state``: the study state after this round's ``tell``.
    """

    round_index: int
    file_name: str
    sha256: str
    content: bytes
    observations: Sequence[tuple]
    returns: Sequence[tuple]
    state: dict


READ_BUSY_MS = 5_000  # a read waits this long for a writer to finish before saying the study is busy
WRITE_BUSY_MS = 30_000


def _connect(path: Path, mode: str, busy_ms: int = WRITE_BUSY_MS) -> sqlite3.Connection:
    uri = path.resolve().as_uri() + f"?mode={mode}"
    conn = sqlite3.connect(uri, uri=True, isolation_level=None, timeout=busy_ms / 1000.0)
    conn.execute("PRAGMA foreign_keys = ON")
    conn.execute(f"PRAGMA busy_timeout = {int(busy_ms)}")
    if mode != "ro":
        conn.execute("PRAGMA synchronous = FULL")
    return conn


def _busy(exc: BaseException) -> bool:
    return "locked" in str(exc) or "busy" in str(exc)


_FULL_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG}


def _sqlite_code(exc: BaseException) -> int | None:
    code = getattr(exc, "sqlite_errorcode", None)
    return None if code is None else int(code) & 0xFF


def disk_full(exc: BaseException) -> bool:
    """Whether ``exc`` says the disk (or a quota, or a file-size limit) is full - not that a file is damaged."""
    if isinstance(exc, sqlite3.Error):
        return _sqlite_code(exc) == sqlite3.SQLITE_FULL or "disk is full" in str(exc)
    return isinstance(exc, OSError) and exc.errno in _FULL_ERRNOS


def disk_failed(exc: BaseException) -> bool:
    """Whether ``exc`` is SQLite's ``disk I/O error`` (what a write past a file-size limit also gives)."""
    return isinstance(exc, sqlite3.Error) and (_sqlite_code(exc) == sqlite3.SQLITE_IOERR or "disk I/O error" in str(exc))


def disk_message(path: Path | str, exc: BaseException, what: str = "nothing was written - the study is as it was "
                 "before") -> str:
    """The one message for a full disk (or a failed one) at ``path``: what happened, what was kept, what to do."""
    if disk_full(exc):
        detail = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        return (f"{path}: the disk is full ({detail}); {what}. Free some space on the disk (or raise the quota or "
                "file-size limit) and try again")
    return (f"{path}: the disk could not be written or read ({exc}; a full disk or a file-size limit gives this "
            f"too); {what}. Check the free space and the disk, then try again")


class StudyStore:
    """An open study store. Use :meth:`create` or :meth:`open`; close it (or use ``with``) when done.

    ``recovered`` is True when opening it rolled back an interrupted write; ``integrity`` is the
    :class:`~.audit.VerifyReport` of the chain check made on opening.
    """

    def __init__(self, path: Path, conn: sqlite3.Connection, readonly: bool = False):
        self.path = path
        self.conn = conn
        self.readonly = readonly
        self.actor = current_actor()  # who this process writes events as (schema 4 on)
        self.recovered = False
        self.version = SCHEMA_VERSION
        self.integrity = audit.VerifyReport(True, 0, "chain")
        self.fresh = False  # a store being created: nothing to verify yet

    # ------------------------------------------------------------------ open / create
    @classmethod
    def create(cls, path: str | Path, config: StudyConfig, name: str | None = None, repetition: int = 0,
               source_toml: str | None = None) -> StudyStore:
        """Create a new store at ``path`` (which must not exist) for ``config``; one transaction.

        The store is written under a temporary name in the same folder and renamed to ``path`` when
        complete (never over an existing file), so an interrupted creation leaves nothing behind.
        """
        path = Path(path)
        if path.exists() or path.is_symlink():
            raise StoreError(f"{path}: already exists; choose another --db file or move the old one away")
        if not path.parent.is_dir():
            raise StoreError(f"{path}: folder {str(path.parent)!r} does not exist")
        tmp = path.with_name(f".{path.name}.{os.getpid()}.creating")
        try:
            with open(tmp, "xb"):
                pass
        except OSError as exc:
            if disk_full(exc):
                raise StoreError(disk_message(path, exc, "no study was created")) from None
            raise StoreError(f"{path}: cannot create the store ({exc.strerror or exc})") from None
        conn = None
        try:
            conn = _connect(tmp, "rw")
            store = cls(tmp, conn)
            store.fresh = True
            store._write_schema(config, name or config.name, repetition, source_toml)
            conn.close()
            conn = None
            try:
                os.link(tmp, path)  # fails if path appeared meanwhile: never replace another store
            except FileExistsError:
                raise StoreError(f"{path}: already exists; choose another --db file or move the old one away") from None
            except OSError:  # no hard links on this file system: rename, having checked just before
                if path.exists():
                    raise StoreError(f"{path}: already exists; choose another --db file") from None
                os.replace(tmp, path)
        except BaseException as exc:
            if conn is not None:
                conn.close()
            tmp.unlink(missing_ok=True)
            for side in (tmp.with_name(tmp.name + "-journal"),):
                side.unlink(missing_ok=True)
            cause = exc.__context__ if isinstance(exc, StoreError) else exc  # a transaction's StoreError keeps it there
            if isinstance(cause, (sqlite3.Error, OSError)) and (disk_full(cause) or disk_failed(cause)):
                raise StoreError(disk_message(path, cause, "no study was created")) from None
            if isinstance(exc, StoreError) and str(exc).startswith(f"{tmp}:"):  # the temporary name is no one's business
                raise StoreError(str(path) + str(exc)[len(str(tmp)):]) from None
            raise
        tmp.unlink(missing_ok=True)
        return cls.open(path)

    @classmethod
    def open(cls, path: str | Path, readonly: bool = False) -> StudyStore:
        """Open an existing store; :class:`StoreError` naming the file for anything it cannot be used for.

        ``readonly`` stores refuse writes (``PRAGMA query_only``) but still open with write access
        when the file allows it, so that an interrupted write (a hot journal) is rolled back.
        """
        path = Path(path)
        if not path.exists():
            raise StoreError(f"{path}: no study store there (file does not exist); create one with `bots study new`")
        if path.is_dir():
            raise StoreError(f"{path}: is a folder, not a study store")
        if not path.is_file():
            raise StoreError(f"{path}: not a study store (not a regular file)")
        journal = path.with_name(path.name + "-journal")
        hot = journal.exists() and journal.stat().st_size > 0
        busy_ms = READ_BUSY_MS if readonly else WRITE_BUSY_MS
        try:
            try:
                conn = _connect(path, "rw", busy_ms)
            except sqlite3.OperationalError:
                if not readonly:
                    raise
                conn = _connect(path, "ro", busy_ms)  # a file we may not write: read it as it is
        except sqlite3.OperationalError as exc:
            if disk_full(exc) or disk_failed(exc):
                raise StoreError(disk_message(path, exc, "the study was not opened, and is as it was")) from None
            raise StoreError(f"{path}: cannot open the store ({exc})") from None
        except sqlite3.DatabaseError as exc:
            raise StoreError(f"{path}: not a BOTS study store (not an SQLite database: {exc})") from None
        store = cls(path, conn, readonly)
        try:
            store._check_schema()
            store.recovered = hot and not journal.exists()
            if readonly:
                conn.execute("PRAGMA query_only = ON")
        except BaseException:
            conn.close()
            raise
        return store

    def _check_schema(self) -> None:
        try:
            app_id = self.conn.execute("PRAGMA application_id").fetchone()[0]
            tables = {r[0] for r in self.conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        except sqlite3.DatabaseError as exc:
            if _busy(exc):
                raise StoreError(f"{self.path}: the study is busy (another program is writing to it); try again in a "
                                 "moment") from None
            if disk_full(exc) or disk_failed(exc):  # rolling back an interrupted write needs the disk
                raise StoreError(disk_message(self.path, exc, "the study was not read, and is as it was")) from None
            if "readonly" in str(exc) or "read-only" in str(exc):
                raise StoreError(f"{self.path}: an interrupted write must be rolled back before the study can be read, "
                                 "but the file cannot be written here (check its permissions, or copy it somewhere "
                                 "writable)") from None
            raise StoreError(f"{self.path}: not a BOTS study store (not an SQLite database: {exc})") from None
        if app_id != APPLICATION_ID or "meta" not in tables:
            what = "an empty file" if self.path.stat().st_size == 0 else "an SQLite database of another application"
            raise StoreError(f"{self.path}: not a BOTS study store ({what}; no BOTS application id / meta table)")
        with self.reading("its meta table"):
            meta = dict(self.conn.execute("SELECT key, value FROM meta").fetchall())
        if meta.get("application") != APPLICATION or "schema_version" not in meta:
            raise StoreError(f"{self.path}: not a BOTS study store (its meta table lacks the BOTS markers)")
        try:
            version = int(meta["schema_version"])
        except (TypeError, ValueError):
            raise StoreError(f"{self.path}: corrupt study store (schema_version {meta['schema_version']!r})") from None
        if version > SCHEMA_VERSION:
            raise StoreError(f"{self.path}: written with store schema version {version} by a newer bots-engine "
                             f"(version {meta.get('written_by', '?')}); this bots-engine {package_version()} reads "
                             f"schema version {SCHEMA_VERSION} or older - upgrade bots-engine to open it")
        if version < 1:
            raise StoreError(f"{self.path}: unsupported store schema version {version}")
        with self.reading("its schema"):
            problems = audit.check_schema(self.conn, version)
        if problems:
            raise StoreError(f"{self.path}: not a study store bots-engine can trust: " + "; ".join(problems))
        self.version = version
        if version < 2:
            self.integrity = audit.VerifyReport(False, 0, "chain", [
                f"written with store schema {version}, before the audit trail: it is read but not written to until it "
                f"is checked and upgraded with `bots study migrate --db {self.path}`"])
            return
        with self.reading("its audit chain"):
            self.integrity = audit.verify(self.conn, full=False)

    def verify(self, full: bool = True) -> audit.VerifyReport:
        """Check the whole audit trail (``full``: every content hash too); see :func:`.audit.verify`."""
        if self.version < 2:  # no chain to check
            return self.integrity
        with self.reading("its audit chain"):
            return audit.verify(self.conn, full=full)

    def _write_schema(self, config: StudyConfig, name: str, repetition: int, source_toml: str | None) -> None:
        with self.transaction() as c:
            c.execute(f"PRAGMA application_id = {APPLICATION_ID}")
            c.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
            for stmt in _SCHEMA.split(";"):
                if stmt.strip():
                    c.execute(stmt)
            meta = {"schema_version": str(SCHEMA_VERSION), "application": APPLICATION, "written_by": package_version()}
            c.executemany("INSERT INTO meta (key, value) VALUES (?, ?)", sorted(meta.items()))
            c.execute("INSERT INTO study VALUES (1, ?, ?, ?, ?, ?, ?, ?, ?)",
                      (name, int(config.seed), int(repetition), config.to_json(), config.to_toml(), source_toml,
                       utc_now(), package_version()))
            self._event(c, "create", None, f"study {name!r} created (seed {config.seed}, schedule "
                                           f"{config.schedule.label}, method {config.optimiser.method})")
            creator = current_person()  # the creator owns the study: only an owner changes who may do what
            self._add_member(c, creator.id, creator.name, "owner")
        self.integrity = audit.VerifyReport(True, 1, "chain")

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> StudyStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ transactions
    @contextlib.contextmanager
    def transaction(self, migrating: bool = False) -> Iterator[sqlite3.Connection]:
        """``BEGIN IMMEDIATE`` ... ``COMMIT``; any exception (``KeyboardInterrupt`` too) rolls back.

        Refused on a store opened read-only, on one at an older schema version (unless
        ``migrating``: only :meth:`migrate_schema` upgrades a file), and on one whose audit trail does
        not verify in full (checked under the write lock: a write would vouch for data someone
        changed). A full disk is a :class:`StoreError` saying so; the store is as it was.
        """
        if self.readonly:
            raise StoreError(f"{self.path}: opened for reading only")
        self._signing_key()  # a signing key that cannot be used refuses the write before it starts
        if self.version < SCHEMA_VERSION and not migrating:
            raise StoreError(self._old_schema_refusal())
        if self.version >= SCHEMA_VERSION and not self.integrity.ok:
            raise StoreError(f"{self.path}: the store's audit trail does not verify ({self.integrity.problems[0]}); "
                             "nothing was written - run `bots study verify` and restore the file from a backup")
        try:
            self.conn.execute("BEGIN IMMEDIATE")
        except sqlite3.OperationalError as exc:
            if _busy(exc):
                raise StoreError(f"{self.path}: the study is busy (another program is writing to it); try again in a "
                                 "moment") from None
            if disk_full(exc) or disk_failed(exc):
                raise StoreError(disk_message(self.path, exc)) from None
            raise StoreError(f"{self.path}: cannot write to the store ({exc})") from None
        try:
            stored = self._stored_version()
            if stored != self.version:  # changed by another program since this one opened the file
                raise StoreError(f"{self.path}: the store's schema version changed to {stored} while it was open; "
                                 "nothing was written - try again")
            if self.version >= SCHEMA_VERSION and not self.fresh:  # under the write lock: no write vouches for edits
                with self.reading("its audit chain"):
                    self.integrity = audit.verify(self.conn, full=True)
                if not self.integrity.ok:
                    raise StoreError(f"{self.path}: the store's audit trail does not verify "
                                     f"({self.integrity.problems[0]}); nothing was written - run `bots study verify` "
                                     "and restore the file from a backup")
            yield self.conn
            self.conn.execute("COMMIT")
            self._log_head()
        except BaseException as exc:
            if self.conn.in_transaction:  # SQLite may already have rolled back (e.g. disk full)
                with contextlib.suppress(sqlite3.Error):
                    self.conn.execute("ROLLBACK")
            self.version = self._stored_version()
            if isinstance(exc, sqlite3.Error) and (disk_full(exc) or disk_failed(exc)):
                raise StoreError(disk_message(self.path, exc)) from None
            raise

    def events(self) -> list[dict]:
        """The audit trail as people read it: ``event, time, kind, round, actor, message`` per event, oldest first
        (``actor``: who made it; events made before schema 4 say :data:`.audit.UNKNOWN_ACTOR`)."""
        if self.version < 2:
            return []
        actor = "COALESCE(actor, ?)" if self.version >= 4 else "?"
        rows = self.query(f"SELECT event_id, time, kind, round_index, {actor}, message FROM events ORDER BY event_id",
                          (audit.UNKNOWN_ACTOR,))
        return [{"event": e, "time": t, "kind": k, "round": r, "actor": a, "message": m} for e, t, k, r, a, m in rows]

    def head(self) -> str | None:
        """The audit chain's head, ``<events>:<hash>`` (:func:`.audit.head`): keep it outside the file."""
        if self.version < 2:
            return None
        with self.reading("its audit chain"):
            return audit.head(self.conn)

    def _log_head(self) -> None:
        """After a write: append the new head to the append-only head log named by ``$BOTS_AUDIT_HEAD_LOG``, if set.

        One line per write - ``time<TAB>file<TAB>head`` - opened for appending only, so the log keeps
        every head the file has had; with ``$BOTS_AUDIT_SIGNING_KEY`` a fourth field signs the line
        (:mod:`.signing`). A log that cannot be written is a StoreError after the write (the write
        itself stands: the message says so).
        """
        target = os.environ.get(HEAD_LOG_ENV)
        if not target or self.version < 2:
            return
        now, file, head = utc_now(), str(Path(self.path).resolve()), audit.head(self.conn)
        line = f"{now}\t{file}\t{head}"
        key = self._signing_key()
        if key is not None:
            from .signing import sign

            line += "\t" + sign(key, now, file, str(head))
        line += "\n"
        try:
            fd = os.open(target, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
            try:
                os.write(fd, line.encode("utf-8"))
            finally:
                os.close(fd)
        except OSError as exc:
            raise StoreError(f"{self.path}: written, but its new audit head could not be appended to the head log "
                             f"{target} (${HEAD_LOG_ENV}): {exc.strerror or exc}; note the head from `bots study status "
                             f"--db {self.path}`") from None

    def _signing_key(self):
        """The deployment's Ed25519 key (``$BOTS_AUDIT_SIGNING_KEY``), read once; None when not configured."""
        from .signing import SIGNING_KEY_ENV, SigningError, load_private

        path = os.environ.get(SIGNING_KEY_ENV)
        if not path or not os.environ.get(HEAD_LOG_ENV):
            return None
        if getattr(self, "_key", None) is None or self._key[0] != path:
            try:
                self._key = (path, load_private(path))
            except SigningError as exc:
                raise StoreError(f"{self.path}: $BOTS_AUDIT_SIGNING_KEY: {exc}; nothing was written") from None
        return self._key[1]

    def require_current_schema(self) -> None:
        """:class:`StoreError` (say to run ``bots study migrate``) when the file is at an older schema version."""
        if self.version < SCHEMA_VERSION:
            raise StoreError(self._old_schema_refusal())

    def _old_schema_refusal(self) -> str:
        before = ("before the audit trail" if self.version < 2 else "before adopted schedule changes were stored"
                  if self.version < 3 else "before audit events named who made them" if self.version < 4
                  else "before studies had members and roles")
        return (f"{self.path}: written with store schema version {self.version}, {before}; this "
                f"bots-engine writes schema {SCHEMA_VERSION} and never upgrades a study as a side effect of another "
                f"command - nothing was written. Upgrade it with `bots study migrate --db {self.path}` (it checks the "
                "file first and records the upgrade in the audit trail), then run this command again")

    def migrate_schema(self, check: Callable[[StudyStore], list[str]]) -> tuple[int, int]:
        """Upgrade the file to :data:`SCHEMA_VERSION` in one transaction; ``(from version, to version)``.

        ``check(store)`` runs under the write lock first and returns the problems that refuse the
        upgrade (:func:`.migration.migrate` passes the consistency checks); any problem raises
        :class:`StoreError` naming the first, and nothing is written. An up-to-date store is left as
        it is (``(v, v)``). After the upgrade the whole new audit trail must verify, or nothing is kept.
        """
        start = self.version
        if start >= SCHEMA_VERSION:
            return start, start
        with self.transaction(migrating=True) as c:
            problems = check(self)
            if problems:
                more = f" (and {len(problems) - 1} more problem(s))" if len(problems) > 1 else ""
                raise StoreError(f"{self.path}: not migrated - the file does not hold together: {problems[0]}{more}; "
                                 "nothing was written. Restore it from a backup made before it was changed")
            if start < 2:
                audit.migrate_to_chain(c)
            if start < 3:
                c.execute(_AMENDMENTS)
            if start < 4:
                c.execute("ALTER TABLE events ADD COLUMN actor TEXT")
            if start < 5:
                c.execute(_MEMBERS)
            audit.migrate_event(c, utc_now(), start, SCHEMA_VERSION, package_version(), self.actor)
            c.execute("UPDATE meta SET value = ? WHERE key = 'schema_version'", (str(SCHEMA_VERSION),))
            c.execute("INSERT OR REPLACE INTO meta (key, value) VALUES ('migrated_by', ?)", (package_version(),))
            c.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
            self.version = SCHEMA_VERSION
            with self.reading("its new audit chain"):
                report = audit.verify(c, full=True)
            if not report.ok:
                raise StoreError(f"{self.path}: not migrated - the upgraded file would not verify ({report.problems[0]}); "
                                 "nothing was written")
        self.integrity = report
        return start, SCHEMA_VERSION

    def _stored_version(self) -> int:
        try:
            return int(dict(self.conn.execute("SELECT key, value FROM meta").fetchall())["schema_version"])
        except (sqlite3.Error, KeyError, ValueError):
            return self.version

    def _event(self, c: sqlite3.Connection, kind: str, round_index: int | None, message: str,
               source_id: int | None = None) -> None:
        audit.append_event(c, utc_now(), kind, round_index, message, source_id, self.actor)

    @contextlib.contextmanager
    def reading(self, what: str) -> Iterator[None]:
        """Anything a damaged or altered file raises while reading becomes one StoreError naming the file."""
        try:
            yield
        except (StoreError, ConfigError):
            raise
        except sqlite3.DatabaseError as exc:
            if _busy(exc):
                raise StoreError(f"{self.path}: the study is busy (another program is writing to it); try again in a "
                                 "moment") from None
            if disk_full(exc) or disk_failed(exc):  # e.g. no room for SQLite's temporary files: not damage
                raise StoreError(disk_message(self.path, exc, f"{what} could not be read; the study is as it "
                                                              "was")) from None
            raise StoreError(f"{self.path}: the study store is damaged ({what}: {exc})") from None
        except (UnicodeDecodeError, json.JSONDecodeError, KeyError, IndexError, TypeError, ValueError,
                AttributeError) as exc:  # AttributeError: stored JSON of the wrong shape (a list for an object)
            raise StoreError(f"{self.path}: the study store is damaged ({what}: {type(exc).__name__}: "
                             f"{' '.join(str(exc).split())[:200]})") from None

    # ------------------------------------------------------------------ reads
    def study(self) -> StudyRow:
        """The study row, its config validated by this bots-engine (StoreError if it no longer validates)."""
        with self.reading("the study row"):
            row = self.conn.execute("SELECT name, seed, repetition, config_json, config_toml, source_toml, created, "
                                    "package_version FROM study WHERE id = 1").fetchone()
            if row is None:
                raise StoreError(f"{self.path}: corrupt study store (no study row)")
            try:
                config = StudyConfig.from_json(row[3])
            except ConfigError as exc:
                raise StoreError(f"{self.path}: the stored configuration does not validate with this bots-engine "
                                 f"{package_version()}: " + "; ".join(exc.problems)) from None
            amendments = self.amendments()
            now = amendments[-1] if amendments else None
            return StudyRow(str(row[0]), int(row[1]), int(row[2]), now.config if now else config,
                            now.config_toml if now else row[4], row[5], row[6], row[7], config, tuple(amendments))

    def amendments(self) -> list[Amendment]:
        """The adopted changes of the remaining rounds, oldest first (none before schema 3)."""
        if self.version < 3:
            return []
        with self.reading("the amendments table"):
            rows = self.conn.execute("SELECT amendment_id, from_round, config_json, config_toml, change, reason, "
                                     "evidence_json, adopted_by, created FROM amendments ORDER BY amendment_id"
                                     ).fetchall()
            out = []
            for r in rows:
                try:
                    cfg = StudyConfig.from_json(r[2])
                except ConfigError as exc:
                    raise StoreError(f"{self.path}: amendment {r[0]}'s configuration does not validate with this "
                                     f"bots-engine {package_version()}: " + "; ".join(exc.problems)) from None
                out.append(Amendment(int(r[0]), int(r[1]), cfg, str(r[3]), str(r[4]), str(r[5]),
                                     None if r[6] is None else json.loads(r[6]), str(r[7]), str(r[8])))
            return out

    def rounds(self) -> list[RoundRow]:
        """All proposed rounds, by round index."""
        with self.reading("the rounds table"):
            rows = self.conn.execute("SELECT round_index, phase, size, first_slot, status, prior_id, created, recorded "
                                     "FROM rounds ORDER BY round_index").fetchall()
            return [RoundRow(int(r[0]), str(r[1]), int(r[2]), int(r[3]), str(r[4]), str(r[5]), r[6], r[7]) for r in rows]

    def round(self, round_index: int) -> RoundRow | None:
        return next((r for r in self.rounds() if r.round_index == round_index), None)

    def pending_round(self) -> RoundRow | None:
        """The proposed round whose data have not been recorded yet (at most one)."""
        return next((r for r in self.rounds() if r.status == STATUS_PROPOSED), None)

    def last_recorded_round(self) -> RoundRow | None:
        done = [r for r in self.rounds() if r.status == STATUS_RECORDED]
        return done[-1] if done else None

    def proposal(self, round_index: int) -> RoundProposal:
        with self.reading(f"round {round_index}'s proposal"):
            return proposal_from_dict(json.loads(self.proposal_json(round_index)))

    def proposal_json(self, round_index: int) -> str:
        with self.reading(f"round {round_index}'s proposal"):
            row = self.conn.execute("SELECT proposal_json FROM rounds WHERE round_index = ?", (round_index,)).fetchone()
            if row is None:
                raise StoreError(f"{self.path}: round {round_index} has not been proposed")
            return str(row[0])

    def state_after(self, round_index: int) -> dict | None:
        """The study state snapshot taken after round ``round_index``'s ``tell`` (None if none)."""
        if round_index < 0:
            return None
        with self.reading(f"the study state after round {round_index}"):
            row = self.conn.execute("SELECT state_json FROM snapshots WHERE round_index = ?", (round_index,)).fetchone()
            return None if row is None else json.loads(row[0])

    def latest_state(self) -> dict | None:
        """The snapshot after the highest recorded round (None before the first ``tell``)."""
        with self.reading("the latest study state"):
            row = self.conn.execute("SELECT state_json FROM snapshots ORDER BY round_index DESC LIMIT 1").fetchone()
            return None if row is None else json.loads(row[0])

    def sources(self, active_only: bool = False) -> list[SourceRow]:
        sql = ("SELECT source_id, round_index, file_name, sha256, size_bytes, rows, recorded, active FROM sources"
               + (" WHERE active = 1" if active_only else "") + " ORDER BY source_id")
        with self.reading("the sources table"):
            return [SourceRow(int(r[0]), int(r[1]), str(r[2]), str(r[3]), int(r[4]), int(r[5]), r[6], bool(r[7]))
                    for r in self.conn.execute(sql)]

    def active_source(self, round_index: int) -> SourceRow | None:
        return next((s for s in self.sources(True) if s.round_index == round_index), None)

    def source_content(self, source_id: int) -> bytes:
        with self.reading("a stored log file"):
            row = self.conn.execute("SELECT content FROM sources WHERE source_id = ?", (source_id,)).fetchone()
            if row is None:
                raise StoreError(f"{self.path}: no source file with id {source_id}")
            return bytes(row[0])

    def query(self, sql: str, params: Sequence[Any] = ()) -> list[tuple]:
        """Rows of a read-only query (used by the exports); a damaged file is a StoreError."""
        with self.reading("a table"):
            return self.conn.execute(sql, params).fetchall()

    def dump(self) -> str:
        """Every table's content as SQL text, in a stable order (for audits and tests)."""
        return "\n".join(self.conn.iterdump())

    # ------------------------------------------------------------------ writes
    def add_proposal(self, proposal: RoundProposal, config: StudyConfig) -> RoundRow:
        """Store a proposed round, its prior and its slot assignments; one transaction.

        If the round is already stored (another process proposed it first) nothing is written and
        the stored round is returned.
        """
        from ..optimisation.space import make_space

        names = make_space(config.policy).names
        prior = cast(GaussianPrior, proposal.prior)  # the rounds of a real study have their prior
        pid = prior_id(prior)
        with self.transaction() as c:
            if c.execute("SELECT 1 FROM rounds WHERE round_index = ?", (proposal.round_index,)).fetchone():
                return self.round(proposal.round_index)  # type: ignore[return-value]
            c.execute("INSERT OR IGNORE INTO priors VALUES (?, ?)", (pid, dumps(prior.to_dict())))
            c.execute("INSERT INTO rounds VALUES (?, ?, ?, ?, ?, ?, ?, ?, NULL)",
                      (proposal.round_index, proposal.phase, proposal.size, proposal.first_slot, STATUS_PROPOSED, pid,
                       dumps(proposal_to_dict(proposal)), utc_now()))
            c.executemany("INSERT INTO assignments VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                          _assignment_rows(proposal, names, pid))
            self._event(c, "propose", proposal.round_index,
                        f"round {proposal.round_index} ({proposal.phase}) proposed: slots {proposal.first_slot}.."
                        f"{proposal.first_slot + proposal.size - 1}")
        return self.round(proposal.round_index)  # type: ignore[return-value]

    def record_round(self, rec: RecordedRound, replace: bool, reason: str = "") -> None:
        """Store one round's observations, returns and state snapshot; one transaction.

        Without ``replace`` the round must be ``proposed``; with it the round must be ``recorded``
        and its previous observations and returns are deleted (its source file is kept, inactive);
        the ``replace`` event keeps ``reason``.
        """
        with self.transaction() as c:
            self._check_status(c, rec.round_index, STATUS_RECORDED if replace else STATUS_PROPOSED)
            if replace:
                later = c.execute("SELECT MIN(round_index) FROM rounds WHERE round_index > ? AND status = ?",
                                  (rec.round_index, STATUS_RECORDED)).fetchone()[0]
                if later is not None:  # recorded by another process since the replace was checked
                    raise StoreError(f"{self.path}: round {later} was recorded while round {rec.round_index} was being "
                                     "replaced; only the last recorded round can be replaced - nothing was written")
                c.execute("UPDATE sources SET active = 0 WHERE round_index = ? AND active = 1", (rec.round_index,))
                c.execute("DELETE FROM observations WHERE round_index = ?", (rec.round_index,))
                c.execute("DELETE FROM returns WHERE round_index = ?", (rec.round_index,))
            now = utc_now()
            cur = c.execute("INSERT INTO sources (round_index, file_name, sha256, size_bytes, rows, content, recorded, "
                            "active) VALUES (?, ?, ?, ?, ?, ?, ?, 1)",
                            (rec.round_index, rec.file_name, rec.sha256, len(rec.content), len(rec.observations),
                             rec.content, now))
            sid = cast(int, cur.lastrowid)  # set by the INSERT
            self._write_observations(c, rec, sid)
            c.executemany("INSERT INTO returns VALUES (?, ?, ?, ?, ?, ?)",
                          [(s, rec.round_index, r, n, d, sid) for s, r, n, d in rec.returns])
            self._write_snapshot(c, rec.round_index, rec.state, now)
            c.execute("UPDATE rounds SET status = ?, recorded = ? WHERE round_index = ?",
                      (STATUS_RECORDED, now, rec.round_index))
            stored = c.execute("SELECT COUNT(*) FROM observations WHERE source_id = ?", (sid,)).fetchone()[0]
            if stored != len(rec.observations):  # something in the file (a trigger?) changed what was written
                raise StoreError(f"{self.path}: {stored} of {len(rec.observations)} rows were stored; nothing was "
                                 "written - run `bots study verify`")
            verb = "replaced" if replace else "recorded"
            self._event(c, "replace" if replace else "record", rec.round_index,
                        f"round {rec.round_index} {verb} from {rec.file_name!r} (sha256 {rec.sha256}, "
                        f"{len(rec.observations)} rows, {len(rec.returns)} participants)"
                        + (f"; reason: {reason}" if replace and reason else ""), sid)

    def add_amendment(self, config: StudyConfig, from_round: int, change: str, reason: str, evidence: dict | None,
                      adopted_by: str) -> Amendment:
        """Adopt ``config`` for rounds ``from_round`` on; one transaction with its ``adopt`` event.

        Only between rounds: every round before ``from_round`` recorded and none at or after it
        proposed (checked under the write lock, so a round proposed meanwhile refuses it). The
        rules on *what* may change are the caller's (:func:`.lifecycle.adopt`).
        """
        with self.transaction() as c:
            stored = c.execute("SELECT round_index, status FROM rounds ORDER BY round_index").fetchall()
            done = [r for r, st in stored if st == STATUS_RECORDED]
            if [r for r, _ in stored] != list(range(from_round)) or done != list(range(from_round)):
                raise StoreError(f"{self.path}: a change can be adopted only between rounds, from the next round to be "
                                 f"proposed; the store has {len(done)} recorded round(s) and {len(stored)} proposed "
                                 f"(asked: from round {from_round}) - nothing was written")
            now = utc_now()
            cur = c.execute("INSERT INTO amendments (from_round, config_json, config_toml, change, reason, "
                            "evidence_json, adopted_by, created) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                            (int(from_round), config.to_json(), config.to_toml(), change, reason,
                             None if evidence is None else dumps(evidence), adopted_by, now))
            aid = cast(int, cur.lastrowid)
            self._event(c, "adopt", int(from_round), f"from round {from_round}: {change} - adopted by {adopted_by}: "
                                                     f"{reason}", aid)
        return next(a for a in self.amendments() if a.amendment_id == aid)

    # ------------------------------------------------------------------ members (schema 5)
    def members(self) -> dict[str, tuple[str, str]]:
        """``{person key: (name, role)}`` now: each person's last member row, those removed left out.

        Empty for a file from before schema 5 (it has no member list: an *open* study, see
        :mod:`.access`). Rows no ``member`` event wrote are not members (``verify`` reports them).
        """
        if self.version < 5:
            return {}
        with self.reading("the members table"):
            rows = self.conn.execute(
                "SELECT m.person, m.name, m.role FROM members m JOIN events e ON e.kind = 'member' "
                "AND e.source_id = m.member_id ORDER BY m.member_id").fetchall()
        now: dict[str, tuple[str, str]] = {}
        for person, name, role in rows:
            now[str(person)] = (str(name), str(role))
        return {k: v for k, v in now.items() if v[1] != REMOVED}

    def member_rows(self) -> list[dict]:
        """:meth:`members` as rows: ``person, name, role`` each, in the order they were first given a role."""
        return [{"person": k, "name": n, "role": r} for k, (n, r) in self.members().items()]

    def _add_member(self, c: sqlite3.Connection, person: str, name: str, role: str) -> None:
        cur = c.execute("INSERT INTO members (person, name, role, set_by, created) VALUES (?, ?, ?, ?, ?)",
                        (person, name, role, self.actor, utc_now()))
        what = f"{name} ({person})" if name != person else person
        text = f"{what} removed from the study" if role == REMOVED else f"{what} is now {role}"
        self._event(c, "member", None, text, cast(int, cur.lastrowid))

    def set_member(self, person: str, role: str, name: str | None = None) -> None:
        """Give ``person`` (a member key) ``role`` - or :data:`REMOVED` - in one transaction with its ``member`` event.

        The study keeps at least one owner: removing or demoting the last one is refused. Who may
        call this is :func:`.access.require`'s business (an owner, or the operator on the command line).
        """
        problem = actor_problem(person)
        if problem:
            raise StoreError(f"member: {problem}")
        if role not in (*ROLES, REMOVED):
            raise StoreError(f"member role {role!r}: must be one of {', '.join(ROLES)} (or {REMOVED!r})")
        self.require_current_schema()
        with self.transaction() as c:
            before = self.members()
            old = before.get(person)
            if role == REMOVED and old is None:
                raise StoreError(f"{self.path}: {person!r} is not a member of this study; nothing was written")
            owners = [k for k, (_, r) in before.items() if r == "owner"]
            if old is not None and old[1] == "owner" and role != "owner" and owners == [person]:
                raise StoreError(f"{self.path}: {person!r} is the study's only owner; make someone else owner first "
                                 "- nothing was written")
            shown = (name or (old[0] if old else person)).strip()
            problem = actor_problem(shown)
            if problem:
                raise StoreError(f"member name: {problem}")
            self._add_member(c, person, shown, role)

    def _check_status(self, c: sqlite3.Connection, round_index: int, expected: str) -> None:
        row = c.execute("SELECT status FROM rounds WHERE round_index = ?", (round_index,)).fetchone()
        if row is None or row[0] != expected:
            raise StoreError(f"{self.path}: round {round_index} changed while the log was being recorded "
                             f"(expected status {expected!r}, found {None if row is None else row[0]!r}); "
                             "nothing was written - check `bots study status` and try again")

    @staticmethod
    def _write_observations(c: sqlite3.Connection, rec: RecordedRound, source_id: int) -> None:
        r = rec.round_index
        c.executemany("INSERT INTO observations VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                      ((s, d, r, f, a, p, w, g, source_id, line) for s, d, f, a, p, w, g, line in rec.observations))

    @staticmethod
    def _write_snapshot(c: sqlite3.Connection, round_index: int, state: dict, now: str) -> None:
        c.execute("INSERT OR REPLACE INTO snapshots VALUES (?, ?, ?)", (round_index, dumps(state), now))


def _assignment_rows(proposal: RoundProposal, names: Sequence[str], pid: str) -> list[tuple]:
    rows = []
    for b, slot in enumerate(proposal.slots):
        values = None if proposal.values is None else dumps(dict(zip(names, map(float, proposal.values[b]))))
        rows.append((int(slot), proposal.round_index, proposal.phase, *map(float, proposal.beta[b]),
                     *map(float, proposal.noise_sd[b]), values, pid))
    return rows


def is_within(path: Path, folder: Path) -> bool:
    """Whether ``path`` resolves to a location inside ``folder``."""
    try:
        path.resolve().relative_to(folder.resolve())
    except ValueError:
        return False
    return True


def safe_file_name(name: str, default: str = "log.csv", max_length: int = 120) -> str:
    """A user-supplied file name reduced to a harmless base name.

    Drops any folder part (``/`` and ``\\``), replaces characters other than letters, digits,
    ``.``, ``-`` and ``_`` by ``_``, strips leading dots (no hidden files, no ``..``) and caps the
    length; an empty result becomes ``default``.
    """
    base = str(name).replace("\\", "/").split("/")[-1]
    cleaned = "".join(ch if (ch.isascii() and ch.isalnum()) or ch in "._-" else "_" for ch in base)
    cleaned = cleaned.lstrip(".")[:max_length]
    return cleaned if cleaned.strip("_") else default


def study_file_name(raw: str) -> tuple[str | None, str]:
    """The file a new study's name becomes (``pilot-2027`` -> ``pilot-2027.db``), or None and why it is refused.

    Folder separators and ``..`` are refused rather than silently dropped; other characters outside
    letters, digits, ``.``, ``-`` and ``_`` become ``_`` (and the page says so before the file is made).
    """
    raw = str(raw or "").strip()
    if not raw:
        return None, "Give the new study file a name."
    if "/" in raw or "\\" in raw or ".." in raw:
        return None, (f"{raw!r} is not a file name: it contains a folder separator or '..'. Use letters, digits, "
                      "'.', '-' and '_' (the file goes into the study folder above).")
    name = safe_file_name(raw, default="study.db")
    return (name if name.endswith(".db") else name + ".db"), ""
