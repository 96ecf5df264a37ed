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
identical bit for bit whatever the number of workers, the cluster or the order tasks finished in.
"""

from __future__ import annotations

import datetime as dt
import json
import sqlite3
from pathlib import Path

from ..provenance import engine_fingerprint

DB_NAME = "results.sqlite"
_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS results (
    key TEXT PRIMARY KEY, status TEXT NOT NULL CHECK (status IN ('done', 'failed')), metrics_json TEXT,
    per_round_json TEXT, error TEXT, finished TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS timings (
    key TEXT PRIMARY KEY, seconds REAL, worker TEXT, peak_memory_mb REAL, finished TEXT NOT NULL);
"""


def _now() -> str:
    return dt.datetime.now(dt.UTC).replace(microsecond=0).isoformat().replace("+00:00", "Z")


class SweepResults:
    """The results table of one sweep folder (created on first use)."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.path = self.folder / DB_NAME
        self.conn = sqlite3.connect(self.path, timeout=30.0, isolation_level=None)
        self.conn.execute("PRAGMA synchronous = FULL")
        self.conn.executescript(_SCHEMA)

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> SweepResults:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ writes (one transaction each)
    def save_sweep(self, name: str, text: str, source: str = "", base: str = "") -> None:
        """Keep the sweep file (its text, where it was and the folder its presets are looked up in)."""
        with self.conn:
            self.conn.execute("BEGIN IMMEDIATE")
            for key, value in (("sweep_name", name), ("sweep_toml", text), ("engine", engine_fingerprint()),
                               ("sweep_source", source), ("sweep_base", base)):
                self.conn.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (key, value))

    def record(self, key: str, outcome: dict | None, error: str | None = None) -> None:
        """Store a finished task: ``outcome`` from :func:`.tasks.run_task`, or the ``error`` it raised."""
        now = _now()
        with self.conn:
            self.conn.execute("BEGIN IMMEDIATE")
            if outcome is None:
                self.conn.execute("INSERT OR REPLACE INTO results VALUES (?, 'failed', NULL, NULL, ?, ?)",
                                  (key, str(error or "failed"), now))
                return
            self.conn.execute("INSERT OR REPLACE INTO results VALUES (?, 'done', ?, ?, NULL, ?)",
                              (key, json.dumps(outcome["metrics"], allow_nan=True),
                               json.dumps(outcome["per_round"], allow_nan=True), now))
            self.conn.execute("INSERT OR REPLACE INTO timings VALUES (?, ?, ?, ?, ?)",
                              (key, outcome.get("seconds"), outcome.get("worker"), outcome.get("peak_memory_mb"), now))

    # ------------------------------------------------------------------ reads
    def done_keys(self) -> set[str]:
        return {k for (k,) in self.conn.execute("SELECT key FROM results WHERE status = 'done'")}

    def rows(self) -> dict[str, dict]:
        """Every stored task: ``{key: {"status", "metrics", "per_round", "error", "finished"}}``."""
        out = {}
        for key, status, metrics, per_round, error, finished in self.conn.execute("SELECT * FROM results"):
            out[key] = {"status": status, "metrics": json.loads(metrics) if metrics else None,
                        "per_round": json.loads(per_round) if per_round else None, "error": error,
                        "finished": finished}
        return out

    def timings(self) -> dict[str, dict]:
        return {k: {"seconds": s, "worker": w, "peak_memory_mb": m, "finished": f}
                for k, s, w, m, f in self.conn.execute("SELECT * FROM timings")}

    def meta(self) -> dict[str, str]:
        return dict(self.conn.execute("SELECT key, value FROM meta"))


def open_results(folder: str | Path) -> SweepResults:
    """The results of an existing sweep folder (``FileNotFoundError`` naming it when there are none)."""
    path = Path(folder) / DB_NAME
    if not path.is_file():
        raise FileNotFoundError(f"{folder}: no sweep results here (no {DB_NAME}); run `bots sweep SWEEP.toml --out "
                                f"{folder}` first")
    return SweepResults(folder)
