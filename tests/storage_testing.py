"""Helpers for the study-store tests (``tests/test_storage_*.py``): decision-log rows, fingerprints, the ``bots`` command.

The fixtures ``db`` (round 0 proposed) and ``study`` (rounds 0 and 1 recorded) are in ``conftest.py``.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

from bots_engine import storage
from bots_engine.storage.store import StudyStore

ROOT = Path(__file__).resolve().parent.parent
HEADER = ["participant", "day", "C", "H", "D", "action", "probability", "reward"]


def log_rows(slots, days=10, reward="12.5"):
    """Valid decision-log rows: every slot logs ``days`` days (line k + 2 holds rows[k])."""
    return [[str(s), str(d), "1", "0.25", "0.5", "1", "0.25", reward] for s in slots for d in range(days)]


def log_csv(rows, header=HEADER) -> bytes:
    return ("\n".join(",".join(r) for r in [header, *rows]) + "\n").encode("utf-8")


def edit_row(rows, k, col, value):
    """``rows`` with row ``k``'s column ``col`` set to ``value`` (changed in place, returned)."""
    rows[k][HEADER.index(col)] = value
    return rows


def store_fingerprint(db) -> tuple[str, str]:
    """Every table's content and the file's bytes."""
    with StudyStore.open(db, readonly=True) as store:
        dump = store.dump()
    return dump, hashlib.sha256(db.read_bytes()).hexdigest()


def file_fingerprint(db: Path) -> str:
    """The store's bytes: a read must not change a single one."""
    return hashlib.sha256(db.read_bytes()).hexdigest()


def run_sql(db: Path, *statements: str) -> None:
    """Edit a store behind bots-engine's back (what an attacker or a stray tool would do)."""
    import sqlite3

    with sqlite3.connect(db) as c:
        for sql in statements:
            c.execute(sql)


def rehearsed_study(folder: Path, rounds: int = 2) -> Path:
    """The tiny study of ``conftest.TINY`` in ``folder/base.db`` with its first ``rounds`` rounds rehearsed."""
    from conftest import TINY

    from bots_engine.config import StudyConfig

    db = folder / "base.db"
    storage.create_study(StudyConfig.from_dict(TINY), db)
    for _ in range(rounds):
        storage.next_round(db, folder / "round")
        assert storage.simulate_round(db).status == "recorded"
    return db


def record_rows(db, rows, **kw):
    return storage.record(db, log_csv(rows), source_name="log.csv", **kw)


def bots(*args: str, env: dict | None = None, timeout: int = 120) -> subprocess.CompletedProcess:
    """``python -m bots_engine.cli ARGS`` in the repository root."""
    return subprocess.run([sys.executable, "-m", "bots_engine.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, **(env or {})})


TINY_STUDY = ('name = "pilot"\n[schedule]\nmrt_size = 12\nsobol_size = 4\nbatch_sizes = [4, 4]\nepisode_length = 20\n'
              '[optimiser]\nmethod = "bots-budget"\nnum_restarts = 1\nraw_samples = 16\nmc_samples = 32\n')


def mrt_study(folder: Path, toml: str = TINY_STUDY, name: str = "pilot", record: bool = True) -> Path:
    """A study file ``folder/<name>.db`` made through ``bots study``, its MRT proposed and (``record``) simulated."""
    from bots_engine.cli import main

    folder.mkdir(parents=True, exist_ok=True)
    cfg = folder / f"{name}.toml"
    cfg.write_text(toml, encoding="utf-8")
    db = folder / f"{name}.db"
    assert main(["study", "new", str(cfg), "--db", str(db)]) == 0
    assert main(["study", "next", "--db", str(db), "--out", str(folder / f"{name}-r0")]) == 0
    if record:
        assert main(["study", "simulate-round", "--db", str(db)]) == 0
    return db


def strip_members(db: Path) -> None:
    """The file as a bots-engine before schema 5 wrote it: no members table, no ``member`` events (the others
    renumbered and chained again, as they were written), everything else as it is."""
    import sqlite3

    from bots_engine.storage import audit

    with sqlite3.connect(db) as c:
        has_actor = audit.has_actor_column(c)
        cols = "time, kind, round_index, message, source_id, content_hash, source_hash" + (", actor" if has_actor else "")
        kept = c.execute(f"SELECT {cols} FROM events WHERE kind != 'member' ORDER BY event_id").fetchall()
        c.execute("DELETE FROM events")
        previous = audit.GENESIS
        for i, row in enumerate(kept, start=1):
            previous = audit.chain_link(previous, *row[:7], *(row[7:] if has_actor else ()))
            c.execute(f"INSERT INTO events (event_id, {cols}, chain_hash) VALUES ({', '.join('?' * (len(row) + 2))})",
                      (i, *row, previous))
        c.execute("DROP TABLE IF EXISTS members")


def _say_schema(db: Path, version: int) -> None:
    import sqlite3

    with sqlite3.connect(db) as c:
        c.execute("UPDATE meta SET value = ? WHERE key = 'schema_version'", (str(version),))
        c.execute(f"PRAGMA user_version = {int(version)}")


def as_schema_4(db: Path) -> None:
    """The file as schema 4 (actors, no members) - what a study made by the previous bots-engine looks like."""
    strip_members(db)
    _say_schema(db, 4)


def strip_actors(db: Path) -> None:
    """The file as a bots-engine before schema 4 wrote it: no members, its events without the actor column, their
    chain hashes without the actor (everything else as it is)."""
    import sqlite3

    from bots_engine.storage import audit

    strip_members(db)
    with sqlite3.connect(db) as c:
        previous = audit.GENESIS
        for eid, time, kind, rnd, msg, sid, content, src in c.execute(
                "SELECT event_id, time, kind, round_index, message, source_id, content_hash, source_hash FROM events "
                "ORDER BY event_id").fetchall():
            previous = audit.chain_link(previous, time, kind, rnd, msg, sid, content, src)
            c.execute("UPDATE events SET chain_hash = ? WHERE event_id = ?", (previous, eid))
        c.execute("ALTER TABLE events DROP COLUMN actor")


def as_schema_3(db: Path) -> None:
    """The file as schema 3 (no actors) - what a study made by the bots-engine before schema 4 looks like."""
    strip_actors(db)
    _say_schema(db, 3)
