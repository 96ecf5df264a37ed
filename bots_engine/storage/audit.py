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
import re
import sqlite3
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import cast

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
               "source_id": "INTEGER", "content_hash": "TEXT", "source_hash": "TEXT", "chain_hash": "TEXT",
               "actor": "TEXT"},
    "amendments": {"amendment_id": "INTEGER", "from_round": "INTEGER", "config_json": "TEXT", "config_toml": "TEXT",
                   "change": "TEXT", "reason": "TEXT", "evidence_json": "TEXT", "adopted_by": "TEXT",
                   "created": "TEXT"},
    "members": {"member_id": "INTEGER", "person": "TEXT", "name": "TEXT", "role": "TEXT", "set_by": "TEXT",
                "created": "TEXT"},
}
CHAIN_COLUMNS = ("source_id", "content_hash", "source_hash", "chain_hash")  # added by schema version 2
AMENDMENTS_TABLE = "amendments"  # added by schema version 3 (an adopted change of the remaining schedule or method)
ACTOR_COLUMN = "actor"  # added by schema version 4: who made the event (NULL for events made before it)
UNKNOWN_ACTOR = "unknown (before schema 4)"  # how an event without an actor is shown
MEMBERS_TABLE = "members"  # added by schema version 5: who may do what in the study (one row per change)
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


def amendment_content(c: sqlite3.Connection, amendment_id: int) -> str:
    if not _has_table(c, AMENDMENTS_TABLE):  # a schema-3 event in a file whose amendments were removed
        return _sha("adopt", "null")
    row = c.execute("SELECT amendment_id, from_round, config_json, config_toml, change, reason, evidence_json, "
                    "adopted_by, created FROM amendments WHERE amendment_id = ?", (amendment_id,)).fetchone()
    return _sha("adopt", json.dumps(list(row) if row else None))


def member_content(c: sqlite3.Connection, member_id: int) -> str:
    if not _has_table(c, MEMBERS_TABLE):
        return _sha("member", "null")
    row = c.execute("SELECT member_id, person, name, role, set_by, created FROM members WHERE member_id = ?",
                    (member_id,)).fetchone()
    return _sha("member", json.dumps(list(row) if row else None))


def source_hash(c: sqlite3.Connection, source_id: int) -> str:
    row = c.execute("SELECT content FROM sources WHERE source_id = ?", (source_id,)).fetchone()
    return hashlib.sha256(bytes(row[0])).hexdigest() if row else ""


def chain_link(previous: str, time: str, kind: str, round_index: int | None, message: str, source_id: int | None,
               content: str, source: str | None, actor: str | None = None) -> str:
    """The event's chain hash. The actor (schema 4 on) is part of it, so who made an event cannot be changed
    afterwards; an event made before schema 4 has none and hashes as it did."""
    parts = [previous, time, kind, "" if round_index is None else str(round_index), message,
             "" if source_id is None else str(source_id), content, source or ""]
    return _sha(*parts) if actor is None else _sha(*parts, "actor", actor)


def has_actor_column(c: sqlite3.Connection) -> bool:
    return any(row[1] == ACTOR_COLUMN for row in c.execute("PRAGMA table_info(events)"))


def event_content(c: sqlite3.Connection, kind: str, round_index: int | None, source_id: int | None) -> tuple[str, str | None]:
    """``(content_hash, source_hash)`` of an event of this kind, from what the tables hold now."""
    if kind == "create":
        return study_content(c), None
    if kind == "propose":
        return proposal_content(c, int(cast(int, round_index))), None
    if kind in ("record", "replace"):  # these kinds are logged with a round and a source
        return (record_content(c, int(cast(int, round_index)), int(cast(int, source_id))),
                source_hash(c, int(cast(int, source_id))))
    if kind == "adopt":  # logged with the round it applies from; its source_id is the amendment's id
        return amendment_content(c, int(cast(int, source_id))), None
    if kind == "member":  # a change of who may do what; its source_id is the member row's id
        return member_content(c, int(cast(int, source_id))), None
    return _sha(kind, "" if round_index is None else str(round_index)), None  # e.g. "migrate": no data of its own


def append_event(c: sqlite3.Connection, time: str, kind: str, round_index: int | None, message: str,
                 source_id: int | None = None, actor: str | None = None) -> None:
    """Write an event, hashing what it wrote and who made it (``actor``, schema 4 on) and chaining it to the last event
    (inside the write's transaction)."""
    last = c.execute("SELECT chain_hash FROM events ORDER BY event_id DESC LIMIT 1").fetchone()
    previous = (last[0] if last and last[0] else GENESIS)
    content, src = event_content(c, kind, round_index, source_id)
    if not has_actor_column(c):  # a file being upgraded from before schema 2 writes its events before the column
        actor = None
    chain = chain_link(previous, time, kind, round_index, message, source_id, content, src, actor)
    if actor is None:
        c.execute("INSERT INTO events (time, kind, round_index, message, source_id, content_hash, source_hash, "
                  "chain_hash) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                  (time, kind, round_index, message, source_id, content, src, chain))
    else:
        c.execute("INSERT INTO events (time, kind, round_index, message, source_id, content_hash, source_hash, "
                  "chain_hash, actor) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                  (time, kind, round_index, message, source_id, content, src, chain, actor))


# ----------------------------------------------------------------------------- the anchor outside the file
ANCHOR_PATTERN = re.compile(r"^(\d{1,12}):([0-9a-f]{12,64})$")


def head(c: sqlite3.Connection) -> str | None:
    """The chain's head as an anchor, ``<events>:<chain hash of the last event>`` (None: no event yet).

    Kept outside the file (printed after every write, in the export manifest, appended to the head
    log), it pins the file's history: :func:`check_anchor` finds a later rewrite of the whole file
    with recomputed hashes, or a cut of its last events, which no check of the file alone can.
    """
    row = c.execute("SELECT COUNT(*), (SELECT chain_hash FROM events ORDER BY event_id DESC LIMIT 1) FROM events").fetchone()
    return None if not row or not row[0] or not row[1] else f"{int(row[0])}:{row[1]}"


def parse_anchor(text: str) -> tuple[int, str]:
    """``(events, hash prefix)`` of an anchor ``N:HASH`` (at least 12 hex digits); ValueError naming the form."""
    m = ANCHOR_PATTERN.match(str(text).strip().lower())
    if not m or int(m.group(1)) < 1:
        raise ValueError(f"an anchor is <events>:<chain hash> as `bots study status` prints it (e.g. 7:3fa9c0d2e81b...), "
                         f"at least 12 hex digits; got {str(text)[:80]!r}")
    return int(m.group(1)), m.group(2)


def check_anchor(c: sqlite3.Connection, anchor: str) -> list[str]:
    """What contradicts the anchor (an earlier head of this file kept elsewhere); [] when the file extends it."""
    n, prefix = parse_anchor(anchor)
    chain = [h for (h,) in c.execute("SELECT chain_hash FROM events ORDER BY event_id")]
    if n > len(chain):
        return [f"the anchor {n}:{prefix[:12]}... was taken after event {n}, but the file holds {len(chain)} event(s): "
                "its last events were removed since (the file was cut back, or an older copy restored)"]
    if not (chain[n - 1] or "").startswith(prefix):
        return [f"event {n}'s chain hash is {(chain[n - 1] or '')[:12]}..., not the anchor's {prefix[:12]}...: the file "
                "was rewritten since the anchor was taken (its hashes recomputed), or it is another study's file"]
    return []


# ----------------------------------------------------------------------------- checks
def schema_problems(c: sqlite3.Connection, columns: dict[str, dict[str, str]], indexes: frozenset[str] | set[str] = frozenset(),
                    what: str = "bots-engine") -> list[str]:
    """Problems with the tables, columns, declared types, indexes, triggers and views of an SQLite file.

    ``columns`` maps each table to ``{column: declared type}``: anything else - an unknown table,
    index, trigger or view, a missing table, a column added, missing or of another type - is a
    problem. Shared by the study store and the sweep store (``sweeps/store.py``).
    """
    problems = []
    objects = c.execute("SELECT type, name FROM sqlite_master WHERE name NOT LIKE 'sqlite_%'").fetchall()
    for kind, name in objects:
        if kind in ("trigger", "view"):
            problems.append(f"it has a {kind} {name!r} that {what} did not create (it could change what is "
                            "stored or read)")
        elif kind == "table" and name not in columns:
            problems.append(f"it has an unknown table {name!r}")
        elif kind == "index" and name not in indexes:
            problems.append(f"it has an unknown index {name!r}")
    tables = {n for k, n in objects if k == "table"}
    for table, want in columns.items():
        if table not in tables:
            problems.append(f"table {table!r} is missing")
            continue
        found = {row[1]: (row[2] or "").upper() for row in c.execute(f"PRAGMA table_info({table})")}
        if found != want:
            extra = sorted(set(found) - set(want))
            missing = sorted(set(want) - set(found))
            retyped = sorted(k for k in set(found) & set(want) if found[k] != want[k])
            parts = [f"extra column(s) {extra}" if extra else "", f"missing column(s) {missing}" if missing else "",
                     f"column(s) of another type {retyped}" if retyped else ""]
            problems.append(f"table {table!r} is not as {what} writes it: " + "; ".join(p for p in parts if p))
    return problems


def check_schema(c: sqlite3.Connection, version: int) -> list[str]:
    """Problems with the tables, columns, types, indexes, triggers and views (empty when the schema is the store's)."""
    want = {table: dict(cols) for table, cols in COLUMNS.items()}
    if version < 5:
        want.pop(MEMBERS_TABLE)
    if version < 3:
        want.pop(AMENDMENTS_TABLE)
    if version < 4:
        want["events"] = {k: v for k, v in want["events"].items() if k != ACTOR_COLUMN}
    if version < 2:
        want["events"] = {k: v for k, v in want["events"].items() if k not in CHAIN_COLUMNS}
    return schema_problems(c, want, INDEXES)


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


KINDS = ("create", "propose", "record", "replace", "adopt", "migrate", "member")


def verify(c: sqlite3.Connection, full: bool = True) -> VerifyReport:
    """Walk the chain from the first event and recompute what each event wrote; then check what no event covers.

    Always: every link; the study row and every proposal (small) against their events; and the
    structure (:func:`structure`): every row of every table covered by the event that wrote it
    (no proposal, log, observation, return, assignment, prior or study state without one), every
    event's rows present, round statuses and the stored study states agreeing with the events,
    numeric columns holding numbers. With ``full`` also the recorded logs: their bytes and every
    observation, return and state derived from them (what opening a store skips, to stay quick).

    **What the file alone cannot show.** The chain vouches for every event *up to the last one
    stored*: removing the last events together with exactly the rows they wrote - and restoring what
    they changed (a round's status back to ``proposed``, a replaced log back to active) - leaves a
    file that is, byte for byte in its tables, the store as it was before those events; it
    verifies, and the removed round can be recorded again. No check of the file alone can tell
    such a consistent truncation of the tail from the earlier store: that needs the chain head
    (the last ``chain_hash``, or the event count) kept outside the file - issue 20's outside
    anchor. Every other deletion (an event alone, a round's rows alone, a round in the middle)
    is found here.
    """
    problems: list[str] = []
    actor_sql = ACTOR_COLUMN if has_actor_column(c) else "NULL"
    events = c.execute("SELECT event_id, time, kind, round_index, message, source_id, content_hash, source_hash, "
                       f"chain_hash, {actor_sql} FROM events ORDER BY event_id").fetchall()
    previous = GENESIS
    active = {sid for (sid,) in c.execute("SELECT source_id FROM sources WHERE active = 1")}
    for event_id, time, kind, rnd, message, sid, content, src, chain, actor in events:
        where = f"event {event_id} ({kind}{'' if rnd is None else f' round {rnd}'})"
        if chain is None:
            problems.append(f"{where} has no hash: the audit chain is missing from it")
            break
        if chain_link(previous, time, kind, rnd, message, sid, content, src, actor) != chain:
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
        problems += structure(c, events)
    return VerifyReport(not problems, len(events), "full" if full else "chain", problems)


def schema1_events(c: sqlite3.Connection) -> list[tuple]:
    """The events of a schema-1 store (no chain columns) in :func:`verify`'s shape, each record event given its log.

    A schema-1 event does not name its log: the ``k``-th record/replace event of a round is taken to
    have stored the ``k``-th log (by ``source_id``) of that round - as :func:`migrate_to_chain` hashes them.
    """
    sources: dict[int, list[int]] = {}
    for sid, rnd in c.execute("SELECT source_id, round_index FROM sources ORDER BY source_id"):
        sources.setdefault(rnd, []).append(sid)
    out = []
    for event_id, time, kind, rnd, message in c.execute(
            "SELECT event_id, time, kind, round_index, message FROM events ORDER BY event_id").fetchall():
        sid = sources[rnd].pop(0) if kind in ("record", "replace") and sources.get(rnd) else None
        out.append((event_id, time, kind, rnd, message, sid, None, None, None))
    return out


def structure(c: sqlite3.Connection, events: list[tuple]) -> list[str]:
    """Problems with what the tables hold that the events do not account for (and the reverse); see :func:`verify`."""
    problems: list[str] = []
    kinds = [e[2] for e in events]
    if not events or kinds[0] != "create":
        problems.append("the first event is not the study's creation")
    odd = sorted({k for k in kinds if k not in KINDS})
    if odd:
        problems.append(f"event kind(s) {odd} are not ones bots-engine writes")
    if kinds.count("create") > 1:
        problems.append("the study's creation is recorded more than once")
    proposed: dict[int, int] = {}
    recorded: dict[int, tuple[int, int | None]] = {}  # round -> (event id, source id) of its last record/replace
    named: dict[int, int] = {}  # source id -> the event that stored it
    for event_id, _, kind, rnd, _, sid, *_ in events:
        if kind == "propose":
            if rnd in proposed:
                problems.append(f"round {rnd} was proposed twice (events {proposed[rnd]} and {event_id})")
            proposed.setdefault(rnd, event_id)
        elif kind in ("record", "replace"):
            if rnd not in proposed:
                problems.append(f"event {event_id} records round {rnd} before any event proposed it")
            recorded[rnd] = (event_id, sid)
            if sid is None:
                problems.append(f"event {event_id} ({kind} round {rnd}) names no stored log: the log it recorded is "
                                "gone")
            elif sid in named:
                problems.append(f"log source {sid} is claimed by two events ({named[sid]} and {event_id})")
            else:
                named[sid] = event_id
    rounds = c.execute("SELECT round_index, phase, size, status FROM rounds ORDER BY round_index").fetchall()
    indices = [r[0] for r in rounds]
    if indices != list(range(len(indices))):
        gaps = sorted(set(range(max(indices, default=-1) + 1)) - set(indices))
        problems.append(f"round(s) {gaps} are missing between the stored rounds {indices[0]}..{indices[-1]}")
    statuses = [r[3] for r in rounds]
    if "proposed" in statuses[:-1]:
        problems.append(f"round {indices[statuses.index('proposed')]} is marked proposed but a later round is stored")
    for rnd in sorted(set(proposed) - set(indices)):
        problems.append(f"round {rnd} was proposed (event {proposed[rnd]}) but is not in the store: it was removed "
                        "behind the store's back")
    sources = {sid: (rnd, active, rows) for sid, rnd, active, rows in
               c.execute("SELECT source_id, round_index, active, rows FROM sources")}
    for sid in sorted(set(named) - set(sources)):
        problems.append(f"event {named[sid]} recorded log source {sid}, which is no longer in the store")
    for sid in sorted(set(sources) - set(named)):
        problems.append(f"log source {sid} (round {sources[sid][0]}) was stored by no event: it was added, or its "
                        "event removed, behind the store's back")
    round_of_event = {e[0]: e[3] for e in events}
    for sid, (rnd, _, _) in sorted(sources.items()):
        if sid in named and round_of_event[named[sid]] != rnd:
            problems.append(f"log source {sid} is filed under round {rnd} but event {named[sid]} recorded it for round "
                            f"{round_of_event[named[sid]]}")
    for rnd, _, size, status in rounds:
        if rnd not in proposed:
            problems.append(f"round {rnd} has no propose event (it was added behind the store's back)")
            continue
        n = c.execute("SELECT COUNT(*) FROM assignments WHERE round_index = ?", (rnd,)).fetchone()[0]
        if n != size:
            problems.append(f"round {rnd} has {n} assignment(s) for its {size} participant(s)")
        if status != "recorded":
            if rnd in recorded:
                problems.append(f"round {rnd} was recorded (event {recorded[rnd][0]}) but is marked {status!r}: its "
                                "status was changed behind the store's back")
            continue
        if rnd not in recorded:
            problems.append(f"round {rnd} is marked recorded but no event recorded it")
            continue
        sid = recorded[rnd][1]
        src = c.execute("SELECT source_id, rows FROM sources WHERE round_index = ? AND active = 1", (rnd,)).fetchall()
        if len(src) != 1 or src[0][0] != sid:
            problems.append(f"round {rnd} is marked recorded but its recorded log is not the one its last event "
                            "recorded")
            continue
        rows = c.execute("SELECT COUNT(*) FROM observations WHERE source_id = ?", (sid,)).fetchone()[0]
        if rows != src[0][1]:
            problems.append(f"round {rnd}: {rows} observation(s) stored of the {src[0][1]} its log had")
        back = c.execute("SELECT COUNT(*) FROM returns WHERE source_id = ?", (sid,)).fetchone()[0]
        if back != size:
            problems.append(f"round {rnd}: {back} return(s) stored for its {size} participant(s)")
    problems += _uncovered_rows(c)
    problems += _states(c, rounds)
    problems += _amendments(c, events)
    problems += _members(c, events)
    return problems + check_types(c)


def _has_table(c: sqlite3.Connection, name: str) -> bool:
    return c.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = ?", (name,)).fetchone() is not None


def _members(c: sqlite3.Connection, events: list[tuple]) -> list[str]:
    """Every member row written by exactly one ``member`` event, and every such event's row present."""
    changes = [e for e in events if e[2] == "member"]
    if not _has_table(c, MEMBERS_TABLE):
        return ([f"event {changes[0][0]} changes the study's members, which only a store of schema version 5 or later "
                 "holds: the members table was removed behind the store's back"] if changes else [])
    problems: list[str] = []
    rows = {mid for (mid,) in c.execute("SELECT member_id FROM members")}
    claimed: dict[int, int] = {}
    for event_id, *_, mid in ((e[0], e[5]) for e in changes):
        if mid is None or mid not in rows:
            problems.append(f"event {event_id} changed member row {mid}, which is no longer in the store")
        elif mid in claimed:
            problems.append(f"member row {mid} is claimed by two events ({claimed[mid]} and {event_id})")
        else:
            claimed[mid] = event_id
    for mid in sorted(rows - set(claimed)):
        problems.append(f"member row {mid} was written by no event: someone was given a role behind the store's back")
    return problems


def _amendments(c: sqlite3.Connection, events: list[tuple]) -> list[str]:
    """Every amendment adopted by exactly one ``adopt`` event, at a point between rounds, and the reverse.

    An amendment applies from round ``k``: its event comes after rounds ``0..k-1`` were recorded and
    before round ``k`` (or any later round) was proposed, and ``k`` is the event's round.
    """
    problems: list[str] = []
    adopts = [e for e in events if e[2] == "adopt"]
    if not _has_table(c, AMENDMENTS_TABLE):
        if adopts:
            problems.append(f"event {adopts[0][0]} adopts a schedule change, which only a store of schema version 3 or "
                            "later holds: the amendments table was removed behind the store's back")
        return problems
    rows = {aid: rnd for aid, rnd in c.execute("SELECT amendment_id, from_round FROM amendments")}
    claimed: dict[int, int] = {}
    for event_id, _, _, rnd, _, aid, *_ in adopts:
        if aid is None or aid not in rows:
            problems.append(f"event {event_id} adopted amendment {aid}, which is no longer in the store")
            continue
        if aid in claimed:
            problems.append(f"amendment {aid} is claimed by two events ({claimed[aid]} and {event_id})")
            continue
        claimed[aid] = event_id
        if rows[aid] != rnd:
            problems.append(f"amendment {aid} applies from round {rows[aid]} but event {event_id} adopted it from round "
                            f"{rnd}")
            continue
        before = [e for e in events if e[0] < event_id]
        recorded = {e[3] for e in before if e[2] in ("record", "replace")}
        proposed = {e[3] for e in before if e[2] == "propose"}
        if any(r not in recorded for r in range(rnd)) or any(r >= rnd for r in proposed):
            problems.append(f"event {event_id} adopted a change from round {rnd} other than between rounds "
                            f"{rnd - 1} and {rnd}")
    for aid in sorted(set(rows) - set(claimed)):
        problems.append(f"amendment {aid} (from round {rows[aid]}) was adopted by no event: it was added, or its event "
                        "removed, behind the store's back")
    return problems


def _uncovered_rows(c: sqlite3.Connection) -> list[str]:
    """Rows of the data tables that belong to no stored round or no recorded log."""
    problems = []
    for table in ("observations", "returns"):  # one pass each: no active log, or another round than the log's
        stray, moved = c.execute(
            f"SELECT COALESCE(SUM(s.source_id IS NULL OR s.active != 1), 0), "
            f"COALESCE(SUM(s.round_index IS NOT NULL AND s.round_index != t.round_index), 0) "
            f"FROM {table} t LEFT JOIN sources s ON s.source_id = t.source_id").fetchone()
        what = "observation(s)" if table == "observations" else "return(s)"
        if stray:
            problems.append(f"{stray} {what} belong to no recorded log")
        if moved:
            problems.append(f"{moved} {what} are filed under another round than their log")
    checks = [
        ("assignments", "assignment(s) belong to no stored round", "round_index NOT IN (SELECT round_index FROM rounds)"),
        ("assignments", "assignment(s) name another prior than their round's",
         "prior_id != (SELECT r.prior_id FROM rounds r WHERE r.round_index = assignments.round_index)"),
        ("sources", "log source(s) belong to no stored round", "round_index NOT IN (SELECT round_index FROM rounds)"),
        ("priors", "prior(s) are used by no round",
         "prior_id NOT IN (SELECT prior_id FROM rounds UNION SELECT prior_id FROM assignments)"),
    ]
    for table, what, where in checks:
        n = c.execute(f"SELECT COUNT(*) FROM {table} WHERE {where}").fetchone()[0]
        if n:
            problems.append(f"{n} {what}")
    return problems


def _states(c: sqlite3.Connection, rounds: list[tuple]) -> list[str]:
    """Every recorded round has the study state after it, no other round has one, and each is at the round after it."""
    problems = []
    recorded = {rnd: (phase, size) for rnd, phase, size, status in rounds if status == "recorded"}
    states = [r for (r,) in c.execute("SELECT round_index FROM snapshots ORDER BY round_index")]
    for rnd in sorted(set(recorded) - set(states)):
        problems.append(f"round {rnd} is recorded but no study state is stored after it")
    for rnd in states:
        if rnd not in recorded:
            problems.append(f"a study state is stored after round {rnd}, which is not recorded: the round's record "
                            "was removed behind the store's back")
            continue
        try:  # one parse of the state, in SQLite
            found = c.execute("SELECT json_extract(state_json, '$.round_index', '$.rounds') FROM snapshots "
                              "WHERE round_index = ?", (rnd,)).fetchone()[0]
            at, done = json.loads(found) if isinstance(found, str) else (None, None)
        except (sqlite3.OperationalError, ValueError, TypeError):
            problems.append(f"the study state stored after round {rnd} is not valid JSON")
            continue
        want = [[recorded[r][0], recorded[r][1]] if r in recorded else None for r in range(rnd + 1)]
        if at != rnd + 1 or done != want:
            n = len(done) if isinstance(done, list) else None
            problems.append(f"the study state stored after round {rnd} is at round {at!r} with {n!r} round(s) done; "
                            f"after round {rnd} it must be at round {rnd + 1} with rounds 0..{rnd} done as stored")
    return problems


def migrate_to_chain(c: sqlite3.Connection) -> None:
    """Schema 1 -> 2: add the chain columns and hash every existing event from the data as they are now.

    The chain then vouches for the store from this moment on: events written before the upgrade are
    hashed as found (``bots study migrate`` checks those data against the stored logs first), and a
    ``migrate`` event (:func:`migrate_event`), the last, says so in the log.
    """
    for col, ty in (("source_id", "INTEGER"), ("content_hash", "TEXT"), ("source_hash", "TEXT"), ("chain_hash", "TEXT")):
        c.execute(f"ALTER TABLE events ADD COLUMN {col} {ty}")
    previous = GENESIS
    for event_id, time, kind, rnd, message, sid, *_ in schema1_events(c):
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


def migrate_event(c: sqlite3.Connection, now: str, from_version: int, to_version: int, by: str = "",
                  actor: str | None = None) -> None:
    """The ``migrate`` event that ends an upgrade (what the chain then vouches for is said in its message)."""
    what = ("the audit chain starts here (earlier events hashed as found, after their data were checked)"
            if from_version < 2 else "the audit chain goes on (its every link was checked first)")
    added = [*(["the amendments table (adopted changes of the remaining schedule or method)"] if from_version < 3 else []),
             *([f"who made each event from now on (earlier events: {UNKNOWN_ACTOR})"] if from_version < 4 else []),
             *(["the members table (who may do what; none yet - an open study until an owner is added)"]
               if from_version < 5 else [])]
    append_event(c, now, "migrate", None, f"store migrated from schema version {from_version} to {to_version}"
                                          f"{f' by bots-engine {by}' if by else ''}: {what}; added "
                                          + " and ".join(added), actor=actor)
