"""The study store's audit trail: a hash chain over its events, and the checks that find any edit made behind it.

Clinical studies need to show that their data are the data that were collected. Every event the
store writes (the study created, a round proposed, a round's log recorded or replaced) carries

* ``content_hash`` - a sha256 of exactly what the event wrote, read back from the tables in a
  canonical form: the study row; a proposal with its prior and every slot's assignment; a recorded
  log's bytes, every observation and return derived from it and the study state after it;
* ``source_hash`` - for a record event, the sha256 of the log file's bytes alone (still checkable
  once the round's data have been replaced by a corrected log);
* ``chain_hash`` - a sha256 of the previous event's chain hash and this event's fields, so that no
  event can be changed, removed or inserted without breaking every link after it.

:func:`verify` recomputes all of it and reports the first broken link; :func:`check_schema` refuses
tables, columns or column types the store does not define, and any trigger or view (a trigger
could silently change what a write stores). Cheap checks run whenever a store is opened; the full
content check runs in ``bots study verify``, ``status``, ``export`` and ``next``, and under the write
lock before every write.
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
from collections.abc import Iterable
from dataclasses import dataclass, field

GENESIS = "0" * 64

# the columns of every table and their declared types, as the schema creates them
COLUMNS: dict[str, dict[str, str]] = {
    "meta": {"key": "TEXT", "value": "TEXT"},
    "study": {"id": "INTEGER", "name": "TEXT", "seed": "INTEGER", "repetition": "INTEGER", "config_json": "TEXT",
              "config_toml": "TEXT", "source_toml": "TEXT", "created": "TEXT", "package_version": "TEXT"},
    "priors": {"prior_id": "TEXT", "prior_json": "TEXT"},
    "rounds": {"round_index": "INTEGER", "phase": "TEXT", "size": "INTEGER", "first_slot": "INTEGER", "status": "TEXT",
               "prior_id": "TEXT", "proposal_json": "TEXT", "created": "TEXT", "recorded": "TEXT"},
    "assignments": {"slot": "INTEGER", "round_index": "INTEGER", "phase": "TEXT", "beta_0": "REAL", "beta_1": "REAL",
                    "beta_2": "REAL", "beta_3": "REAL", "sigma_0": "REAL", "sigma_1": "REAL", "sigma_2": "REAL",
                    "sigma_3": "REAL", "values_json": "TEXT", "prior_id": "TEXT"},
    "sources": {"source_id": "INTEGER", "round_index": "INTEGER", "file_name": "TEXT", "sha256": "TEXT",
                "size_bytes": "INTEGER", "rows": "INTEGER", "content": "BLOB", "recorded": "TEXT", "active": "INTEGER"},
    "observations": {"slot": "INTEGER", "day": "INTEGER", "round_index": "INTEGER", "features_json": "TEXT",
                     "action": "INTEGER", "probability": "REAL", "reward": "REAL", "disengaged": "INTEGER",
                     "source_id": "INTEGER", "line": "INTEGER"},
    "returns": {"slot": "INTEGER", "round_index": "INTEGER", "return_value": "REAL", "days_logged": "INTEGER",
                "disengaged": "INTEGER", "source_id": "INTEGER"},
    "snapshots": {"round_index": "INTEGER", "state_json": "TEXT", "created": "TEXT"},
    "events": {"event_id": "INTEGER", "time": "TEXT", "kind": "TEXT", "round_index": "INTEGER", "message": "TEXT",
               "source_id": "INTEGER", "content_hash": "TEXT", "source_hash": "TEXT", "chain_hash": "TEXT"},
}
CHAIN_COLUMNS = ("source_id", "content_hash", "source_hash", "chain_hash")  # added by schema version 2
INDEXES = {"observations_round"}
# numeric columns whose values must be numbers (SQLite would store text in them without complaint)
NUMERIC = {t: [c for c, ty in cols.items() if ty in ("INTEGER", "REAL")] for t, cols in COLUMNS.items()}
NULLABLE_NUMERIC = {("observations", "probability"), ("events", "round_index"), ("events", "source_id")}


def _sha(*parts: str | bytes) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(p if isinstance(p, bytes) else p.encode("utf-8"))
        h.update(b"\x1f")
    return h.hexdigest()


def _rows_hash(rows: Iterable[tuple]) -> str:
    h = hashlib.sha256()
    for row in rows:
        h.update(repr(tuple(row)).encode("utf-8"))
        h.update(b"\n")
    return h.hexdigest()


# ----------------------------------------------------------------------------- what each event wrote
def study_content(c: sqlite3.Connection) -> str:
    row = c.execute("SELECT name, seed, repetition, config_json, config_toml, source_toml FROM study WHERE id = 1"
                    ).fetchone()
    return _sha("study", json.dumps(list(row) if row else None))


def proposal_content(c: sqlite3.Connection, round_index: int) -> str:
    row = c.execute("SELECT r.phase, r.size, r.first_slot, r.prior_id, r.proposal_json, p.prior_json FROM rounds r "
                    "LEFT JOIN priors p USING (prior_id) WHERE r.round_index = ?", (round_index,)).fetchone()
    slots = c.execute("SELECT * FROM assignments WHERE round_index = ? ORDER BY slot", (round_index,))
    return _sha("proposal", json.dumps(list(row) if row else None), _rows_hash(slots))


def record_content(c: sqlite3.Connection, round_index: int, source_id: int) -> str:
    src = c.execute("SELECT round_index, file_name, sha256, size_bytes, rows FROM sources WHERE source_id = ?",
                    (source_id,)).fetchone()
    obs = c.execute("SELECT slot, day, round_index, features_json, action, probability, reward, disengaged, line FROM "
                    "observations WHERE source_id = ? ORDER BY slot, day", (source_id,))
    obs_hash = _rows_hash(obs)
    ret = c.execute("SELECT slot, round_index, return_value, days_logged, disengaged FROM returns WHERE source_id = ? "
                    "ORDER BY slot", (source_id,))
    ret_hash = _rows_hash(ret)
    state = c.execute("SELECT state_json FROM snapshots WHERE round_index = ?", (round_index,)).fetchone()
    return _sha("record", json.dumps(list(src) if src else None), obs_hash, ret_hash, state[0] if state else "")


def source_hash(c: sqlite3.Connection, source_id: int) -> str:
    row = c.execute("SELECT content FROM sources WHERE source_id = ?", (source_id,)).fetchone()
    return hashlib.sha256(bytes(row[0])).hexdigest() if row else ""


def chain_link(previous: str, time: str, kind: str, round_index: int | None, message: str, source_id: int | None,
               content: str, source: str | None) -> str:
    return _sha(previous, time, kind, "" if round_index is None else str(round_index), message,
                "" if source_id is None else str(source_id), content, source or "")


def event_content(c: sqlite3.Connection, kind: str, round_index: int | None, source_id: int | None) -> tuple[str, str | None]:
    """``(content_hash, source_hash)`` of an event of this kind, from what the tables hold now."""
    if kind == "create":
        return study_content(c), None
    if kind == "propose":
        return proposal_content(c, int(round_index)), None
    if kind in ("record", "replace"):
        return record_content(c, int(round_index), int(source_id)), source_hash(c, int(source_id))
    return _sha(kind, "" if round_index is None else str(round_index)), None  # e.g. "migrate": no data of its own


def append_event(c: sqlite3.Connection, time: str, kind: str, round_index: int | None, message: str,
                 source_id: int | None = None) -> None:
    """Write an event, hashing what it wrote and chaining it to the last event (inside the write's transaction)."""
    last = c.execute("SELECT chain_hash FROM events ORDER BY event_id DESC LIMIT 1").fetchone()
    previous = (last[0] if last and last[0] else GENESIS)
    content, src = event_content(c, kind, round_index, source_id)
    chain = chain_link(previous, time, kind, round_index, message, source_id, content, src)
    c.execute("INSERT INTO events (time, kind, round_index, message, source_id, content_hash, source_hash, chain_hash) "
              "VALUES (?, ?, ?, ?, ?, ?, ?, ?)", (time, kind, round_index, message, source_id, content, src, chain))


# ----------------------------------------------------------------------------- checks
def check_schema(c: sqlite3.Connection, version: int) -> list[str]:
    """Problems with the tables, columns, types, indexes, triggers and views (empty when the schema is the store's)."""
    problems = []
    objects = c.execute("SELECT type, name FROM sqlite_master WHERE name NOT LIKE 'sqlite_%'").fetchall()
    for kind, name in objects:
        if kind in ("trigger", "view"):
            problems.append(f"it has a {kind} {name!r} that bots-engine did not create (it could change what is "
                            "stored or read)")
        elif kind == "table" and name not in COLUMNS:
            problems.append(f"it has an unknown table {name!r}")
        elif kind == "index" and name not in INDEXES:
            problems.append(f"it has an unknown index {name!r}")
    tables = {n for k, n in objects if k == "table"}
    for table, columns in COLUMNS.items():
        if table not in tables:
            problems.append(f"table {table!r} is missing")
            continue
        found = {row[1]: (row[2] or "").upper() for row in c.execute(f"PRAGMA table_info({table})")}
        want = dict(columns)
        if table == "events" and version < 2:
            want = {k: v for k, v in want.items() if k not in CHAIN_COLUMNS}
        if found != want:
            extra = sorted(set(found) - set(want))
            missing = sorted(set(want) - set(found))
            retyped = sorted(k for k in set(found) & set(want) if found[k] != want[k])
            parts = [f"extra column(s) {extra}" if extra else "", f"missing column(s) {missing}" if missing else "",
                     f"column(s) of another type {retyped}" if retyped else ""]
            problems.append(f"table {table!r} is not as bots-engine writes it: " + "; ".join(p for p in parts if p))
    return problems


def check_types(c: sqlite3.Connection) -> list[str]:
    """Numeric columns holding something other than numbers (text, blobs) - SQLite allows it, the study must not."""
    problems = []
    for table, columns in NUMERIC.items():
        for col in columns:
            if table == "events" and col in CHAIN_COLUMNS:
                continue
            allowed = "('integer', 'real', 'null')" if (table, col) in NULLABLE_NUMERIC else "('integer', 'real')"
            try:
                bad = c.execute(f"SELECT COUNT(*) FROM {table} WHERE typeof({col}) NOT IN {allowed}").fetchone()[0]
            except sqlite3.OperationalError:
                continue  # a missing column is reported by check_schema
            if bad:
                problems.append(f"{table}.{col}: {bad} value(s) are not numbers")
    return problems


@dataclass
class VerifyReport:
    """What :func:`verify` found: ``ok`` when every link and every content hash holds."""

    ok: bool
    events: int
    checked: str  # "chain" (links only) or "full" (content too)
    problems: list[str] = field(default_factory=list)

    @property
    def summary(self) -> str:
        if self.ok:
            return f"verified: {self.events} events, every link of the audit chain and " + (
                "every content hash hold" if self.checked == "full" else "the event links hold")
        return "NOT verified: " + self.problems[0]


def verify(c: sqlite3.Connection, full: bool = True) -> VerifyReport:
    """Walk the chain from the first event and recompute what each event wrote.

    Always: every link; the study row and every proposal (small) against their events; every
    proposed round has its propose event, every recorded round a record event for its active log,
    each round's assignments, observations and returns the counts the round and its source say, and
    numeric columns hold numbers. With ``full`` also the recorded logs: their bytes and every
    observation, return and state derived from them (what opening a store skips, to stay quick).
    """
    problems: list[str] = []
    events = c.execute("SELECT event_id, time, kind, round_index, message, source_id, content_hash, source_hash, "
                       "chain_hash FROM events ORDER BY event_id").fetchall()
    previous = GENESIS
    active = {sid for (sid,) in c.execute("SELECT source_id FROM sources WHERE active = 1")}
    for event_id, time, kind, rnd, message, sid, content, src, chain in events:
        where = f"event {event_id} ({kind}{'' if rnd is None else f' round {rnd}'})"
        if chain is None:
            problems.append(f"{where} has no hash: the audit chain is missing from it")
            break
        if chain_link(previous, time, kind, rnd, message, sid, content, src) != chain:
            problems.append(f"{where}: the audit chain breaks here - the event was changed, or an event before it "
                            "was removed or inserted")
            break
        previous = chain
        is_record = kind in ("record", "replace")
        if full and is_record and sid is not None and source_hash(c, sid) != src:
            problems.append(f"{where}: the stored log file is not the one recorded (its bytes changed or it is gone)")
            break
        if (not is_record) or (full and sid in active):
            if event_content(c, kind, rnd, sid)[0] != content:
                problems.append(f"{where}: what it wrote has been changed since (the content no longer hashes to the "
                                "recorded value)")
                break
    if not problems:
        problems += _structure(c, events)
    return VerifyReport(not problems, len(events), "full" if full else "chain", problems)


def _structure(c: sqlite3.Connection, events: list[tuple]) -> list[str]:
    problems = []
    proposed = {rnd for _, _, kind, rnd, *_ in events if kind == "propose"}
    recorded = {}
    for _, _, kind, rnd, _, sid, *_ in events:
        if kind in ("record", "replace"):
            recorded[rnd] = sid
    if not events or events[0][2] not in ("create", "migrate"):
        problems.append("the first event is not the study's creation")
    for rnd, size, status in c.execute("SELECT round_index, size, status FROM rounds ORDER BY round_index"):
        if rnd not in proposed:
            problems.append(f"round {rnd} has no propose event (it was added behind the store's back)")
            continue
        n = c.execute("SELECT COUNT(*) FROM assignments WHERE round_index = ?", (rnd,)).fetchone()[0]
        if n != size:
            problems.append(f"round {rnd} has {n} assignment(s) for its {size} participant(s)")
        if status == "recorded":
            sid = recorded.get(rnd)
            src = c.execute("SELECT source_id, rows FROM sources WHERE round_index = ? AND active = 1", (rnd,)).fetchone()
            if sid is None or src is None or src[0] != sid:
                problems.append(f"round {rnd} is marked recorded but its recorded log is not the one its last event "
                                "recorded")
                continue
            rows = c.execute("SELECT COUNT(*) FROM observations WHERE source_id = ?", (sid,)).fetchone()[0]
            if rows != src[1]:
                problems.append(f"round {rnd}: {rows} observation(s) stored of the {src[1]} its log had")
            back = c.execute("SELECT COUNT(*) FROM returns WHERE source_id = ?", (sid,)).fetchone()[0]
            if back != size:
                problems.append(f"round {rnd}: {back} return(s) stored for its {size} participant(s)")
    stray = c.execute("SELECT COUNT(*) FROM observations WHERE source_id NOT IN (SELECT source_id FROM sources WHERE "
                      "active = 1)").fetchone()[0]
    if stray:
        problems.append(f"{stray} observation(s) belong to no recorded log")
    return problems + check_types(c)


def migrate_to_chain(c: sqlite3.Connection, now: str) -> None:
    """Schema 1 -> 2: add the chain columns and hash every existing event from the data as they are now.

    The chain then vouches for the store from this moment on: events written before the upgrade are
    hashed as found (an edit made before the upgrade cannot be detected), and a ``migrate`` event
    says so in the log.
    """
    for col, ty in (("source_id", "INTEGER"), ("content_hash", "TEXT"), ("source_hash", "TEXT"), ("chain_hash", "TEXT")):
        c.execute(f"ALTER TABLE events ADD COLUMN {col} {ty}")
    sources: dict[int, list[int]] = {}
    for sid, rnd in c.execute("SELECT source_id, round_index FROM sources ORDER BY source_id"):
        sources.setdefault(rnd, []).append(sid)
    previous = GENESIS
    for event_id, time, kind, rnd, message in c.execute(
            "SELECT event_id, time, kind, round_index, message FROM events ORDER BY event_id").fetchall():
        sid = sources.get(rnd, [None]).pop(0) if kind in ("record", "replace") and sources.get(rnd) else None
        if kind in ("record", "replace") and sid is None:
            kind_content, src = _sha("orphan-record", str(rnd)), None
        else:
            kind_content, src = event_content(c, kind, rnd, sid)
        if kind in ("record", "replace") and sid is not None:
            active = c.execute("SELECT active FROM sources WHERE source_id = ?", (sid,)).fetchone()[0]
            if not active:
                kind_content = _sha("replaced-before-migration", src or "")
        chain = chain_link(previous, time, kind, rnd, message, sid, kind_content, src)
        c.execute("UPDATE events SET source_id = ?, content_hash = ?, source_hash = ?, chain_hash = ? WHERE event_id = ?",
                  (sid, kind_content, src, chain, event_id))
        previous = chain
    append_event(c, now, "migrate", None, "store upgraded to schema 2: the audit chain starts here (earlier events "
                                          "hashed as found)")
