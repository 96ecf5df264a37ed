"""Speed of the study store on this machine (a script, not a timed test).

    python benchmarks/storage_perf.py [--repeats 3] [--out benchmarks/results/storage_perf.json]

1. ingestion of a 100,000-row decision log: a pending MRT round of 2000 participants x 50 days,
   a synthetic log with full-precision floats (``repr``), recorded through ``storage.record``
   (read + validate + tell + one SQLite transaction); also the rejection of the same log with one
   bad row (validation only), and the store size afterwards.
2. ``next`` latency on the default study (R14 B10, 140 participants) after 13 rounds (130
   participants) simulated through the store: proposing round 13 (resume from the snapshot, GP fit,
   TuRBO(qEI) batch, store the proposal, write the files) and rewriting the files of the already
   proposed round; plus the latency of ``simulate-round`` (simulate + record), ``status`` and
   ``export`` at that point.
"""

from __future__ import annotations

import argparse
import io
import json
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from bots_engine import storage
from bots_engine.config import StudyConfig
from bots_engine.storage.ingest import LogSpec, write_log_rows
from bots_engine.storage.store import StudyStore


def synthetic_log(spec: LogSpec, participants: int, days: int, rng: np.random.Generator) -> bytes:
    """A valid log of ``participants x days`` rows with full-precision random values."""
    slot = np.repeat(np.arange(participants), days)
    day = np.tile(np.arange(days), participants)
    n = slot.size
    obs = np.column_stack([rng.integers(0, 2, n).astype(float), rng.random(n), rng.random(n)])
    buf = io.StringIO()
    write_log_rows(buf, spec, slot, day, obs, rng.integers(0, 4, n), np.full(n, 0.25), rng.random(n) * 200,
                   np.zeros(n, dtype=int))
    return buf.getvalue().encode("utf-8")


def bench_ingest(folder: Path, repeats: int) -> dict:
    cfg = StudyConfig().with_overrides(schedule={"mrt_size": 2000})
    spec = LogSpec.from_config(cfg)
    data = synthetic_log(spec, 2000, cfg.schedule.episode_length, np.random.default_rng(0))
    bad = data.replace(b"\n1999,49,", b"\n1999,50,", 1)  # the last row's day out of range
    times, reject, size = [], [], 0
    for r in range(repeats):
        db = folder / f"ingest_{r}.db"
        storage.create_study(cfg, db)
        storage.next_round(db, folder / f"ingest_{r}")
        t0 = time.perf_counter()
        rejected = storage.record(db, bad, source_name="bad.csv")
        t1 = time.perf_counter()
        report = storage.record(db, data, source_name="log.csv")
        t2 = time.perf_counter()
        assert rejected.status == "rejected" and rejected.error_count == 1, rejected.errors[:3]
        assert report.status == "recorded" and report.rows == 100_000, report.message
        reject.append(t1 - t0)
        times.append(t2 - t1)
        size = db.stat().st_size
    med = statistics.median(times)
    return {"rows": 100_000, "participants": 2000, "days": 50, "file_bytes": len(data), "repeats": repeats,
            "record_median_s": med, "record_min_s": min(times), "rows_per_s": 100_000 / med,
            "reject_one_bad_row_median_s": statistics.median(reject), "store_bytes_after": size}


def bench_next(folder: Path) -> dict:
    cfg = StudyConfig()  # R14 B10, 140 participants
    db = folder / "default.db"
    storage.create_study(cfg, db)
    sim, nxt = [], []
    for _ in range(13):
        t0 = time.perf_counter()
        storage.next_round(db, folder / "round")
        t1 = time.perf_counter()
        storage.simulate_round(db)
        t2 = time.perf_counter()
        nxt.append(t1 - t0)
        sim.append(t2 - t1)
    t0 = time.perf_counter()
    files = storage.next_round(db, folder / "round")
    t1 = time.perf_counter()
    again = storage.next_round(db, folder / "round")
    t2 = time.perf_counter()
    assert files.round_index == 13 and not files.reused and again.reused
    with StudyStore.open(db) as store:
        ask_s = store.proposal(13).ask_seconds
        used = store.query("SELECT COUNT(*) FROM returns")[0][0]
    t3 = time.perf_counter()
    st = storage.status(db)
    t4 = time.perf_counter()
    storage.export(db, folder / "export")
    t5 = time.perf_counter()
    assert used == 130 and st["participants_used"] == 130
    return {"participants_done": used, "next_round_13_s": t1 - t0, "ask_seconds_within": ask_s,
            "next_reused_s": t2 - t1, "simulate_round_median_s": statistics.median(sim),
            "next_bo_rounds_median_s": statistics.median(nxt[2:]), "status_s": t4 - t3, "export_s": t5 - t4,
            "store_bytes": db.stat().st_size}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="benchmarks/results/storage_perf.json")
    args = ap.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        out = {"machine": f"{platform.processor() or platform.machine()}, torch threads 1",
               "ingest_100k_rows": bench_ingest(Path(tmp), args.repeats),
               "next_after_130_participants": bench_next(Path(tmp))}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2))
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
