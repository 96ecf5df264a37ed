"""Helpers shared by the hostile-sweep tests (``tests/test_sweeps_hostile.py``) and the attack
(``benchmarks/attack_sweeps.py``): a tiny sweep file, a listener that is not a Dask scheduler, and
the ways a results file is damaged."""

from __future__ import annotations

import socket
import sqlite3
import threading
from pathlib import Path

SWEEP = """
name = "hostile"
seed = 1
repetitions = {reps}
reference = "ts-update"
methods = [{methods}]
spaces = ["beta"]
scenarios = ["default"]

[[designs]]
name = "tiny"
preset = "tiny-demo.toml"
overrides = {{ schedule = {{ batch_sizes = "R4B3" }} }}
"""
FIRST = "WHERE rowid = (SELECT min(rowid) FROM results)"  # the first stored task


def sweep_file(folder: Path, reps: int = 2, methods: str = '"ts-update"', name: str = "sweep.toml") -> Path:
    """A one-design, one-scenario sweep of the tiny preset at R4B3, written into ``folder``."""
    path = folder / name
    path.write_text(SWEEP.format(reps=reps, methods=methods), encoding="utf-8")
    return path


def listener(reply: bytes | None, after_request: bool = False) -> tuple[int, socket.socket]:
    """A TCP listener on 127.0.0.1 that is not a Dask scheduler: it sends ``reply`` (on connect, or once spoken to)."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)

    def serve() -> None:
        while True:
            try:
                conn, _ = srv.accept()
            except OSError:
                return
            try:
                if after_request:
                    conn.settimeout(5)
                    conn.recv(1024)
                if reply:
                    conn.sendall(reply)
            except OSError:
                pass
            threading.Timer(8, conn.close).start()

    threading.Thread(target=serve, daemon=True).start()
    return srv.getsockname()[1], srv


def sql(statement: str):
    """A damage: run ``statement`` on the SQLite file."""
    def apply(path: Path) -> None:
        with sqlite3.connect(path) as c:
            c.executescript(statement)
    return apply


def raw(fn):
    """A damage: replace the file's bytes by ``fn(bytes)``."""
    def apply(path: Path) -> None:
        path.write_bytes(fn(path.read_bytes()))
    return apply


def set_metric(value_sql: str):
    """A damage: the first task's study-average return set to ``value_sql`` (an SQL expression)."""
    return sql(f"UPDATE results SET metrics_json = json_set(metrics_json, '$.study_average_return', {value_sql}) {FIRST}")
