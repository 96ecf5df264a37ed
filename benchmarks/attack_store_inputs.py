"""Hostile study files, decision logs, cache entries and a full disk: issue 21's items 4-7 (study store part), tallied.

    python benchmarks/attack_store_inputs.py [--out benchmarks/results/attack_store_inputs.json]

``attack(tmp)`` returns one ``{"category", "case", "outcome"}`` per case; ``benchmarks/store_attack.py``
calls it. An outcome starting with "DEFECT" is a bug: a traceback, a hang (every case that could
hang runs under a time limit), a silent wrong result, a silent migration, or saved data changed
by a refused command. An outcome starting with "LIMIT" is what the file alone cannot show and the
docs say so (a consistent truncation of the audit chain's tail: caught only against the head kept outside the file).

Categories:

1. schema migration - a dropped audit chain with ``schema_version`` set back, then ordinary writes
   (must refuse, never migrate); ``bots study migrate`` on laundered and edited files (refused,
   byte-identical), on a genuine schema-1 file (migrated, verified, an audit event) and on an
   up-to-date one (nothing changed);
2. quiet paths - events and rounds deleted behind the store's back: ``verify`` must fail, and a
   refused ``next`` leave the file byte-identical;
3. decision-log bounds - 32k / 128k / 500k-column logs (time-bounded), a 46 MB log of duplicate
   rows (time and peak resident memory of ``storage.record`` in a subprocess: ``VmHWM`` after
   resetting it through ``/proc/self/clear_refs``, Linux), a 51 MB file, a 2 MB line, 300k problems;
4. cache entries - forged class ceilings and summaries (99999, NaN, ±inf, -5e300, wrong types),
   a link to /dev/zero, a FIFO, a folder, an oversized or deeply nested file;
5. full disk - a 2 MB tmpfs filled up (in a user + mount namespace, when the kernel allows it), a
   file-size limit (``RLIMIT_FSIZE`` in a subprocess, SIGXFSZ ignored) and SQLite's own
   ``max_page_count`` (a real ``SQLITE_FULL`` inside a write).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bots_engine import storage  # noqa: E402
from bots_engine.config import StudyConfig  # noqa: E402
from bots_engine.storage.store import SCHEMA_VERSION, StoreError, StudyStore  # noqa: E402

sys.path.insert(0, str(ROOT / "benchmarks"))
from store_attack import call  # noqa: E402 - bots ARGS in this process, as every category runs it

BASE = {"name": "inputs", "seed": 5,
        "schedule": {"mrt_size": 4, "sobol_size": 3, "batch_sizes": "R4B3", "episode_length": 8},
        "optimiser": {"mc_samples": 16, "num_restarts": 1, "raw_samples": 16, "max_iterations": 8, "ts_candidates": 64,
                      "recommendation_participants": 5}}
LOG_SECONDS = 10.0  # a hostile log must be refused or read within this
HANG_S = 60.0  # a call still running after this counts as a hang
DUP_BYTES = 46 * 1000 * 1000
MEMORY_FACTOR = 6.0  # peak memory growth allowed for ingesting a log, in multiples of its size


# ----------------------------------------------------------------------------- helpers
def timed(fn, seconds: float = HANG_S):
    """``(value, error, elapsed)`` of ``fn()`` in a thread; ``error`` is 'hang' when it did not finish in time."""
    box: dict = {}

    def run():
        try:
            box["value"] = fn()
        except BaseException as exc:  # noqa: BLE001
            box["error"] = exc

    t0 = time.perf_counter()
    worker = threading.Thread(target=run, daemon=True)
    worker.start()
    worker.join(seconds)
    if worker.is_alive():
        return None, "hang", time.perf_counter() - t0
    return box.get("value"), box.get("error"), time.perf_counter() - t0


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else "-"


def sql(db: Path, *statements: str) -> None:
    with sqlite3.connect(db) as c:
        c.execute("PRAGMA foreign_keys = OFF")
        for s in statements:
            c.execute(s)


def drop_chain(db: Path, header: bool) -> None:
    sql(db, "DROP TABLE amendments",  # a schema-1 file had neither the chain, nor amendments, nor actors
        *(f"ALTER TABLE events DROP COLUMN {c}" for c in ("actor", "source_id", "content_hash", "source_hash", "chain_hash")),
        "UPDATE meta SET value = '1' WHERE key = 'schema_version'", *(["PRAGMA user_version = 1"] if header else []))


def make_study(tmp: Path, name: str, rounds: int = 2, pending: bool = False) -> Path:
    db = tmp / f"{name}.db"
    storage.create_study(StudyConfig.from_dict(BASE), db)
    for _ in range(rounds):
        storage.next_round(db, tmp / f"{name}-round")
        storage.simulate_round(db)
    if pending:
        storage.next_round(db, tmp / f"{name}-round")
    return db


def pending_log(db: Path, tmp: Path) -> Path:
    """A valid log of ``db``'s pending round, simulated on a copy (what a site would hand in)."""
    copy = tmp / "copies" / f"{db.stem}-{len(list(tmp.glob('copies/*.db')))}.db"
    copy.parent.mkdir(exist_ok=True)
    shutil.copyfile(db, copy)
    rep = storage.simulate_round(copy)
    return copy.parent / f"{copy.name}.logs" / f"round_{rep.round_index}.csv"


def refused_outcome(code, out: str, err: str, changed: bool, want: str, done: str = "refused") -> str:
    if isinstance(code, str):
        return f"DEFECT {code}"
    if "Traceback" in out + err:
        return "DEFECT traceback in the message"
    if changed:
        return "DEFECT the file changed though the command was refused" if code else "DEFECT the file was written"
    if code == 0:
        return "DEFECT it worked (silently)"
    return f"{done}, {want}, file byte-identical" if want in out + err else f"refused, but without {want!r}: " \
        f"{(out + err).strip()[:80]}"


# ----------------------------------------------------------------------------- 1. schema migration
MIGRATE_EDITS = {
    "an edited return": "UPDATE returns SET return_value = return_value + 100 WHERE slot = 0",
    "an edited observation": "UPDATE observations SET reward = reward + 1 WHERE rowid = 3",
    "an edited study state": "UPDATE snapshots SET state_json = json_set(state_json, '$.Y[0]', 1.5) "
                             "WHERE round_index = 1",
    "an edited stored log": "UPDATE sources SET content = CAST('participant,day' AS BLOB) WHERE round_index = 0",
    "an edited assignment": "UPDATE assignments SET beta_1 = beta_1 + 0.5 WHERE slot = 5",
    "an edited prior": "UPDATE priors SET prior_json = json_set(prior_json, '$.mean[0][0]', 9.0) WHERE prior_id = "
                       "(SELECT prior_id FROM rounds WHERE round_index = 1)",
    "a deleted record event": "DELETE FROM events WHERE kind = 'record' AND round_index = 1",
    "a deleted observation": "DELETE FROM observations WHERE rowid = 2",
}


def attack_migration(tmp: Path) -> list[dict]:
    base = make_study(tmp, "mig", pending=True)
    log = pending_log(base, tmp)
    cases = []

    def case(name: str, outcome: str) -> None:
        cases.append({"category": "schema migration", "case": name, "outcome": outcome})

    for header in (False, True):
        label = "header left at 2" if not header else "header set to 1 too"
        for sub in (["simulate-round"], ["next", "--out", str(tmp / "mig-out")], ["record", str(log)]):
            db = tmp / "mig-case.db"
            shutil.copyfile(base, db)
            sql(db, "UPDATE returns SET return_value = return_value + 100 WHERE slot = 0")
            drop_chain(db, header)
            before = sha(db)
            code, out, err = call(["study", sub[0], "--db", str(db), *sub[1:]])
            with sqlite3.connect(db) as c:
                migrated = "migrate" in {k for (k,) in c.execute("SELECT kind FROM events")}
            outcome = ("DEFECT silently migrated" if migrated else
                       refused_outcome(code, out, err, sha(db) != before, "bots study migrate"))
            case(f"edit, drop the chain, schema_version = 1 ({label}), then {sub[0]}", outcome)
        db = tmp / "mig-case.db"
        shutil.copyfile(base, db)
        sql(db, "UPDATE returns SET return_value = return_value + 100 WHERE slot = 0")
        drop_chain(db, header)
        before = sha(db)
        code, out, err = call(["study", "migrate", "--db", str(db)])
        case(f"migrate: a laundered file (edited return, chain dropped, {label})",
             refused_outcome(code, out, err, sha(db) != before, "not migrated"))
    for name, edit in MIGRATE_EDITS.items():
        db = tmp / "mig-case.db"
        shutil.copyfile(base, db)
        drop_chain(db, True)
        sql(db, edit)
        before = sha(db)
        code, out, err = call(["study", "migrate", "--db", str(db)])
        case(f"migrate: a schema-1 file with {name}", refused_outcome(code, out, err, sha(db) != before,
                                                                    "not migrated"))
    # a genuine schema-1 file: migrated, an audit event, verified, and the study goes on
    db = tmp / "mig-case.db"
    shutil.copyfile(base, db)
    drop_chain(db, True)
    code, out, err = call(["study", "migrate", "--db", str(db)])
    with sqlite3.connect(db) as c:
        last = c.execute("SELECT kind, message FROM events ORDER BY event_id DESC LIMIT 1").fetchone()
    ok = storage.verify(db)["ok"]
    if isinstance(code, str) or "Traceback" in out + err:
        outcome = f"DEFECT {code}"
    elif code != 0 or not ok or last[0] != "migrate" or f"from schema version 1 to {SCHEMA_VERSION}" not in last[1]:
        outcome = f"DEFECT not migrated cleanly (exit {code}, verified {ok}, last event {last[0]!r})"
    else:
        rep = storage.simulate_round(db)
        outcome = (f"migrated, a 'migrate' event (1 -> {SCHEMA_VERSION}), verified; the study goes on" if rep.status == "recorded"
                   and storage.verify(db)["ok"] else "DEFECT the migrated study does not go on")
    case("migrate: a genuine schema-1 file", outcome)
    before = sha(db)
    code, out, err = call(["study", "migrate", "--db", str(db)])
    case("migrate: an up-to-date file (after its migration)",
         f"DEFECT {code}" if isinstance(code, str) else "DEFECT the file changed" if sha(db) != before else
         "says it is up to date, file byte-identical" if code == 0 and "already at store schema version" in out
         else f"DEFECT exit {code}: {(out + err).strip()[:80]}")
    db = tmp / "mig-case.db"
    shutil.copyfile(base, db)
    sql(db, "UPDATE returns SET return_value = return_value + 1 WHERE slot = 0")
    before = sha(db)
    code, out, err = call(["study", "migrate", "--db", str(db)])
    case("migrate: an up-to-date file whose content hashes do not hold",
         f"DEFECT {code}" if isinstance(code, str) else "DEFECT the file changed" if sha(db) != before else
         "nothing to migrate, says NOT verified (exit 1), file byte-identical" if code == 1 and "NOT verified" in out
         else f"DEFECT exit {code}: {(out + err).strip()[:80]}")
    return cases


# ----------------------------------------------------------------------------- 2. quiet paths
QUIET = {
    "the last event deleted": ["DELETE FROM events WHERE event_id = (SELECT MAX(event_id) FROM events)"],
    "the last record event deleted and its round set back to proposed": [
        "DELETE FROM events WHERE event_id = (SELECT MAX(event_id) FROM events)",
        "UPDATE rounds SET status = 'proposed', recorded = NULL WHERE round_index = 1"],
    "a recorded round's record removed, its study state kept": [
        "DELETE FROM events WHERE kind = 'record' AND round_index = 1", "DELETE FROM observations WHERE round_index = 1",
        "DELETE FROM returns WHERE round_index = 1", "DELETE FROM sources WHERE round_index = 1",
        "UPDATE rounds SET status = 'proposed', recorded = NULL WHERE round_index = 1"],
    "a recorded round's status set back, its data kept": [
        "UPDATE rounds SET status = 'proposed', recorded = NULL WHERE round_index = 1"],
    "a whole recorded round deleted (its prior left)": [
        *(f"DELETE FROM {t} WHERE round_index = 1" for t in ("events", "observations", "returns", "snapshots",
                                                               "sources", "assignments", "rounds"))],
    "a study state at the wrong round": [
        "UPDATE snapshots SET state_json = json_set(state_json, '$.round_index', 5) WHERE round_index = 1"],
    "a log with no event": ["INSERT INTO sources SELECT 99, round_index, 'extra.csv', sha256, size_bytes, rows, content, "
                            "recorded, 0 FROM sources WHERE source_id = 1"],
    "a proposal with no event": ["INSERT INTO rounds SELECT 2, phase, size, first_slot + 3, 'proposed', prior_id, "
                                 "proposal_json, created, NULL FROM rounds WHERE round_index = 1"],
    "an assignment of no round": ["INSERT INTO assignments SELECT slot + 100, 7, phase, beta_0, beta_1, beta_2, beta_3, "
                                  "sigma_0, sigma_1, sigma_2, sigma_3, values_json, prior_id FROM assignments "
                                  "WHERE slot = 0"],
}
TRUNCATE_RECORD = ["DELETE FROM events WHERE event_id = (SELECT MAX(event_id) FROM events)",
                   "DELETE FROM observations WHERE round_index = 1", "DELETE FROM returns WHERE round_index = 1",
                   "DELETE FROM snapshots WHERE round_index = 1", "DELETE FROM sources WHERE round_index = 1",
                   "UPDATE rounds SET status = 'proposed', recorded = NULL WHERE round_index = 1"]


def attack_quiet(tmp: Path) -> list[dict]:
    base = make_study(tmp, "quiet")
    cases = []
    for name, statements in QUIET.items():
        db = tmp / "quiet-case.db"
        shutil.copyfile(base, db)
        sql(db, *statements)
        before = sha(db)
        code, out, err = call(["study", "verify", "--db", str(db)])
        if isinstance(code, str) or "Traceback" in out + err:
            outcome = f"DEFECT {code}"
        elif code == 0:
            outcome = "DEFECT verifies"
        else:
            code2, out2, err2 = call(["study", "next", "--db", str(db), "--out", str(tmp / "quiet-out")])
            outcome = refused_outcome(code2, out2, err2, sha(db) != before, "does not verify",
                                      done="verify: NOT verified; next refused")
        cases.append({"category": "quiet paths", "case": name, "outcome": outcome})
    # the documented limit: a consistent truncation of the tail
    db = tmp / "quiet-case.db"
    shutil.copyfile(base, db)
    anchor = storage.status(db)["head"]  # the head kept outside the file before the attack
    sql(db, *TRUNCATE_RECORD)
    code, out, err = call(["study", "verify", "--db", str(db)])
    code_a, out_a, err_a = call(["study", "verify", "--db", str(db), "--against", anchor])
    if isinstance(code, str) or isinstance(code_a, str) or "Traceback" in out + err + out_a + err_a:
        outcome = f"DEFECT {code} / {code_a}"
    elif code == 0 and code_a == 1 and "removed since" in out_a:
        outcome = ("the file alone verifies (documented in audit.verify); `verify --against` the head kept outside "
                   "the file: NOT verified, its last events were removed")
    elif code == 0:
        outcome = f"DEFECT verify --against did not catch the truncation (exit {code_a})"
    else:
        outcome = "NOT verified (stricter than documented)"
    cases.append({"category": "quiet paths", "case": "the last record removed with exactly its rows (a consistent "
                  "truncation of the tail)", "outcome": outcome})
    return cases


# ----------------------------------------------------------------------------- 3. decision-log bounds
KNOWN = ["participant", "day", "C", "H", "D", "action", "probability", "reward", "disengaged"]


def _wide_log(columns: int, slots: range) -> bytes:
    extra = [f"x{j}" for j in range(columns - len(KNOWN))]
    rows = [",".join([str(s), "0", "0.5", "0.25", "0.125", "1", "0.25", "1234.5", "0"] + ["7"] * len(extra))
            for s in slots]
    return ("\n".join([",".join(KNOWN + extra), *rows]) + "\n").encode()


def _record_case(db: Path, tmp: Path, name: str, data: bytes, seconds: float = LOG_SECONDS) -> str:
    work = tmp / "log-case.db"
    shutil.copyfile(db, work)
    before = sha(work)
    rep, error, elapsed = timed(lambda: storage.record(work, data, source_name="hostile.csv"), HANG_S)
    if error == "hang":
        return f"DEFECT still running after {HANG_S:g} s"
    if error is not None and not isinstance(error, StoreError):
        return f"DEFECT {type(error).__name__}: {str(error)[:80]}"
    if sha(work) != before:
        return "DEFECT the store changed"
    if error is not None:
        return f"refused before validation in {elapsed:.2f} s: {str(error).split(': ', 1)[-1][:70]}"
    if rep.status != "rejected":
        return f"DEFECT {rep.status}"
    size = sum(len(e.reason) for e in rep.errors) + len(rep.message)
    if elapsed > seconds:
        return f"DEFECT rejected but took {elapsed:.1f} s (bound {seconds:g} s)"
    if len(rep.errors) > 200 or size > 100_000:
        return f"DEFECT {len(rep.errors)} problems listed, {size:,} bytes of messages"
    return (f"rejected in {elapsed:.2f} s, {len(rep.errors)} of {rep.error_count:,} problem(s) listed "
            f"({size:,} bytes), store unchanged")


DUP_CHILD = """
import json, sys, time
sys.path.insert(0, {root!r})
from bots_engine import storage

def status(key):  # kB, from /proc/self/status (Linux)
    for line in open('/proc/self/status'):
        if line.startswith(key + ':'):
            return int(line.split()[1])

data = open({log!r}, 'rb').read()
with open('/proc/self/clear_refs', 'w') as fh:  # reset the peak: VmHWM from here on is the record's own
    fh.write('5')
before = status('VmRSS')
t0 = time.perf_counter()
rep = storage.record({db!r}, data, source_name='dup.csv')
print(json.dumps({{"seconds": time.perf_counter() - t0, "status": rep.status, "errors": len(rep.errors),
                  "total": rep.error_count, "rss_before_kb": before, "rss_peak_kb": status('VmHWM')}}))
"""


def _duplicate_log(path: Path, slots: range, days: int) -> None:
    import numpy as np

    rng = np.random.default_rng(0)
    block = "".join(f"{s},{d},{rng.random()!r},{rng.random()!r},{rng.random()!r},{int(rng.integers(4))},0.25,"
                    f"{rng.random() * 900!r},0\n" for s in slots for d in range(days))
    path.write_text(",".join(KNOWN) + "\n" + block * (DUP_BYTES // len(block)), encoding="utf-8")


def attack_logs(tmp: Path) -> list[dict]:
    db = make_study(tmp, "logs", rounds=1, pending=True)
    with StudyStore.open(db, readonly=True) as store:
        slots = store.pending_round().slots
    cases = []

    def case(name: str, outcome: str) -> None:
        cases.append({"category": "decision-log bounds", "case": name, "outcome": outcome})

    for columns in (32_000, 128_000, 500_000):
        case(f"{columns:,} columns", _record_case(db, tmp, f"{columns}", _wide_log(columns, slots)))
    case("a 51 MB file", _record_case(db, tmp, "big", b"participant," + b"0" * (51 * 1024 * 1024)))
    long_line = (",".join(KNOWN) + "\n" + f"{slots.start},0,0.5,0.25,0.125,1,0.25,1," + "0" * 2_000_000 + "\n").encode()
    case("a 2 MB line", _record_case(db, tmp, "line", long_line))
    many = ",".join(KNOWN) + "\n" + "".join(f"{slots.start},{d % 8},x,0.1,0.1,9,,1,0\n" for d in range(100_001))
    case("300,000 problems", _record_case(db, tmp, "many", many.encode(), seconds=30.0))
    # 46 MB of duplicate rows: time and peak memory in a fresh process
    log = tmp / "dup46.csv"
    _duplicate_log(log, slots, 8)
    work = tmp / "dup.db"
    shutil.copyfile(db, work)
    before = sha(work)
    try:
        done = subprocess.run([sys.executable, "-c", DUP_CHILD.format(root=str(ROOT), log=str(log), db=str(work))],
                              capture_output=True, text=True, timeout=300)
    except subprocess.TimeoutExpired:
        case("a 46 MB log of duplicate rows", "DEFECT still running after 300 s")
        return cases
    if done.returncode != 0:
        case("a 46 MB log of duplicate rows", f"DEFECT {done.stderr.strip().splitlines()[-1][:100]}")
        return cases
    res = json.loads(done.stdout.strip().splitlines()[-1])
    size = log.stat().st_size
    growth = (res["rss_peak_kb"] - res["rss_before_kb"]) * 1024
    if sha(work) != before:
        outcome = "DEFECT the store changed"
    elif res["status"] != "rejected":
        outcome = f"DEFECT {res['status']}"
    elif growth > MEMORY_FACTOR * size:
        outcome = f"DEFECT peak memory grew by {growth / 1e6:.0f} MB for a {size / 1e6:.0f} MB log"
    else:
        outcome = (f"rejected in {res['seconds']:.1f} s, peak memory +{growth / 1e6:.0f} MB over the "
                   f"{res['rss_before_kb'] / 1024:.0f} MB before ({growth / size:.1f}x the file), {res['errors']} of "
                   f"{res['total']:,} problems listed, store unchanged")
    case("a 46 MB log of duplicate rows", outcome)
    return cases


# ----------------------------------------------------------------------------- 4. cache entries
def attack_cache(tmp: Path) -> list[dict]:
    from bots_engine.simulation import cache
    from bots_engine.study.class_ceiling import CeilingSettings

    quick = CeilingSettings(mrt_draws=1, search_points=8, search_participants=4, refine_points=2, children=2,
                            refine_steps=1, refine_participants=4, evaluation_participants=16)
    config = StudyConfig.from_dict(BASE)
    folder = tmp / "cache"
    clean_summary = cache.cached_summary(config, 1, folder, workers=1)
    clean_ceiling = cache.cached_class_ceiling(config, quick, folder)
    s_path, c_path = cache.cache_path(config, 1, folder), cache.ceiling_path(config, quick, folder)
    s_good, c_good = s_path.read_bytes(), c_path.read_bytes()
    cases = []

    def forge(path: Path, good: bytes, how) -> None:
        if path.is_symlink() or path.exists():
            if path.is_dir() and not path.is_symlink():
                path.rmdir()
            else:
                path.unlink()
        if isinstance(how, bytes):
            path.write_bytes(how)
        elif how == "dev-zero":
            path.symlink_to("/dev/zero")
        elif how == "fifo":
            os.mkfifo(path)
        elif how == "folder":
            path.mkdir()
        else:
            doc = json.loads(good)
            how(doc)
            path.write_text(json.dumps(doc))

    def number(kind: str, value):
        def change(doc):
            if kind == "ceiling":
                doc["ceiling"]["value"] = value
                doc["ceiling"]["per_draw"] = [value]
            else:
                doc["summary"]["study_average_return"].update(mean=value, per_rep=[value])
        return change

    def text(good: bytes, kind: str, literal: str) -> bytes:
        doc = json.loads(good)
        value = doc["ceiling"]["value"] if kind == "ceiling" else doc["summary"]["study_average_return"]["mean"]
        return good.decode().replace(json.dumps(value), literal).encode()

    forgeries = {
        "99999": lambda k, g: number(k, 99999.0), "-5e300": lambda k, g: number(k, -5e300),
        "NaN": lambda k, g: text(g, k, "NaN"), "+inf": lambda k, g: text(g, k, "Infinity"),
        "-inf": lambda k, g: text(g, k, "-Infinity"), "1e999 (overflows)": lambda k, g: text(g, k, "1e999"),
        "a text for the number": lambda k, g: number(k, "lots"),
        "a list for the object": lambda k, g: (lambda d: d.update({"ceiling" if k == "ceiling" else "summary": [1]})),
        "another entry's key": lambda k, g: (lambda d: d.update(key="0" * 64)),
        "a link to /dev/zero": lambda k, g: "dev-zero", "a FIFO": lambda k, g: "fifo", "a folder": lambda k, g: "folder",
        "5 MB": lambda k, g: b" " * (5 * 1024 * 1024), "100k-deep nesting": lambda k, g: b"[" * 100_000 + b"]" * 100_000,
        "garbage bytes": lambda k, g: os.urandom(512),
    }
    for kind, path, good, load in (
            ("ceiling", c_path, c_good, lambda: cache.cached_class_ceiling(config, quick, folder, compute=False)),
            ("summary", s_path, s_good, lambda: cache.load_cached_summary(config, 1, folder))):
        for name, make in forgeries.items():
            forge(path, good, make(kind, good))
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                value, error, _ = timed(load, 20.0)
            warned = [w for w in caught if issubclass(w.category, cache.CacheEntryWarning)]
            if error == "hang":
                outcome = "DEFECT hangs"
            elif error is not None:
                outcome = f"DEFECT {type(error).__name__}: {str(error)[:80]}"
            elif value is not None:
                outcome = "DEFECT shown as a result"
            elif not warned:
                outcome = "DEFECT refused without a warning"
            else:
                outcome = "a miss with a warning naming the file"
            label = "class ceiling" if kind == "ceiling" else "summary"
            cases.append({"category": "cache entries", "case": f"{label}: {name}", "outcome": outcome})
        forge(path, good, good)
    # a forged entry is recomputed, and the result is the clean one
    forge(s_path, s_good, number("summary", 99999.0))
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        again = cache.cached_summary(config, 1, folder, workers=1)
    same = again.study_average_return == clean_summary.study_average_return
    cases.append({"category": "cache entries", "case": "summary: 99999, then cached_summary",
                  "outcome": "recomputed: the clean numbers, bit for bit" if same else "DEFECT a different result"})
    forge(c_path, c_good, number("ceiling", 99999.0))
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        again_c = cache.cached_class_ceiling(config, quick, folder)
    cases.append({"category": "cache entries", "case": "class ceiling: 99999, then cached_class_ceiling",
                  "outcome": "recomputed: the clean numbers" if again_c == clean_ceiling else "DEFECT a different result"})
    return cases


# ----------------------------------------------------------------------------- 5. full disk
def _can_mount_tmpfs() -> bool:
    if not sys.platform.startswith("linux") or shutil.which("unshare") is None:
        return False
    probe = subprocess.run(["unshare", "--user", "--map-root-user", "--mount", "sh", "-c",
                            "mount -t tmpfs -o size=64k tmpfs /tmp"], capture_output=True, timeout=30)
    return probe.returncode == 0


def _disk_outcome(code: int | str, text: str, changed: bool, want: str = "the disk is full") -> str:
    if isinstance(code, str) or "Traceback" in text:
        return f"DEFECT {str(code)[:40]} {text.strip()[-80:]}"
    if "damaged" in text:
        return "DEFECT calls a full disk 'the study store is damaged'"
    if changed:
        return "DEFECT the store changed"
    if code == 0:
        return "DEFECT exit 0"
    return f"'{want}' named, store byte-identical" if want in text else f"refused without {want!r}: {text.strip()[:80]}"


def attack_full_disk(tmp: Path) -> list[dict]:
    base = make_study(tmp, "disk", pending=True)
    log = pending_log(base, tmp)
    cases = []

    def case(name: str, outcome: str) -> None:
        cases.append({"category": "full disk", "case": name, "outcome": outcome})

    if _can_mount_tmpfs():
        py = sys.executable
        commands = {"record": f"study record --db $M/s.db {log}",
                    "simulate-round": "study simulate-round --db $M/s.db",
                    "next (files written beside the store)": "study next --db $M/s.db --out $M/out",
                    "export": "study export --db $M/s.db --out $M/export",
                    "new": f"study new {ROOT}/presets/default.toml --db $M/new.db"}
        for name, args in commands.items():
            out = tmp / "disk-out.txt"
            script = (f"M={tmp}/mnt; mkdir -p $M; mount -t tmpfs -o size=2m tmpfs $M || exit 97\n"
                      f"cp {base} $M/s.db; sha256sum < $M/s.db > {tmp}/before.txt\n"
                      "dd if=/dev/zero of=$M/fill bs=1k 2>/dev/null\n"
                      f"timeout 120 {py} -m bots_engine.cli {args} > {out} 2>&1; echo \"exit $?\" >> {out}\n"
                      f"sha256sum < $M/s.db > {tmp}/after.txt; ls -a $M > {tmp}/ls.txt\n")
            done = subprocess.run(["unshare", "--user", "--map-root-user", "--mount", "bash", "-c", script], cwd=ROOT,
                                  capture_output=True, text=True, timeout=300)
            text = out.read_text() if out.exists() else done.stderr
            last = text.strip().splitlines()[-1] if text.strip() else ""
            code = int(last.split()[-1]) if last.startswith("exit ") else f"no exit status ({done.returncode})"
            if code == 124:
                case(f"tmpfs 2 MB, full: {name}", "DEFECT hangs (over 120 s)")
                continue
            changed = (tmp / "before.txt").read_text() != (tmp / "after.txt").read_text()
            outcome = _disk_outcome(code, text, changed)
            if name == "new" and ".new.db" in (tmp / "ls.txt").read_text():
                outcome = "DEFECT a temporary file was left behind"
            case(f"tmpfs 2 MB, full: {name}", outcome)
    else:
        case("tmpfs 2 MB, full", "skipped: no user namespace to mount a tmpfs here (the file-size limit cases run)")
    # RLIMIT_FSIZE: the store may not grow past its size + 100 bytes
    db = tmp / "fsize.db"
    shutil.copyfile(base, db)
    before = sha(db)
    limit = db.stat().st_size + 100
    code = ("import resource, signal, sys\nsignal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
            f"resource.setrlimit(resource.RLIMIT_FSIZE, ({limit}, {limit}))\nfrom bots_engine.cli import main\n"
            f"sys.exit(main(['study', 'record', '--db', {str(db)!r}, {str(log)!r}]))\n")
    try:
        done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
        case("RLIMIT_FSIZE (store size + 100 bytes): record",
             _disk_outcome(done.returncode, done.stdout + done.stderr, sha(db) != before, want="the disk"))
    except subprocess.TimeoutExpired:
        case("RLIMIT_FSIZE (store size + 100 bytes): record", "DEFECT hangs")
    # SQLite's own SQLITE_FULL inside a write: the pending round's real record, with no page left to grow into
    from bots_engine.storage.ingest import LogSpec, read_table, validate
    from bots_engine.storage.lifecycle import _recorded_round, _study_at

    db = tmp / "pages.db"
    shutil.copyfile(base, db)
    before = sha(db)
    try:
        with StudyStore.open(db) as store:
            info = store.study()
            pending = store.pending_round()
            spec = LogSpec.from_config(info.config)
            data = log.read_bytes()
            parsed = validate(read_table(data, spec)[0], spec, pending.slots)[0]
            outcome_ = parsed.outcome(pending.slots, spec.episode_length)
            study = _study_at(store, info, pending.round_index)
            study.tell(outcome_, proposal=store.proposal(pending.round_index))
            rec = _recorded_round(pending.round_index, pending, parsed, outcome_.returns, study.state_dict(), data,
                                  "log.csv", hashlib.sha256(data).hexdigest())
            pages = store.conn.execute("PRAGMA page_count").fetchone()[0]
            store.conn.execute(f"PRAGMA max_page_count = {pages}")
            store.record_round(rec, replace=False)
        outcome = "DEFECT the write went through"
    except StoreError as exc:
        outcome = _disk_outcome(2, str(exc), sha(db) != before)
    except Exception as exc:  # noqa: BLE001
        outcome = f"DEFECT {type(exc).__name__}: {str(exc)[:80]}"
    case("SQLite max_page_count (a real SQLITE_FULL) inside record's write transaction", outcome)
    return cases


CATEGORIES = {"schema migration": attack_migration, "quiet paths": attack_quiet, "decision-log bounds": attack_logs,
              "cache entries": attack_cache, "full disk": attack_full_disk}


def attack(tmp: Path) -> list[dict]:
    """Every case of the five categories (see the module docstring), run in folders under ``tmp``."""
    cases = []
    for name, fn in CATEGORIES.items():
        folder = Path(tmp) / name.split(" ")[0]
        folder.mkdir(parents=True, exist_ok=True)
        try:
            cases += fn(folder)
        except Exception as exc:  # noqa: BLE001 - a category that breaks is itself a defect
            cases.append({"category": name, "case": "the category as a whole",
                          "outcome": f"DEFECT {type(exc).__name__}: {str(exc)[:120]}"})
    return cases


def main_(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", nargs="*", help="categories to run (default all)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "attack_store_inputs.json")
    args = ap.parse_args(argv)
    if args.only:
        for name in list(CATEGORIES):
            if not any(o in name for o in args.only):
                CATEGORIES.pop(name)
    with tempfile.TemporaryDirectory() as tmpdir:
        t0 = time.perf_counter()
        cases = attack(Path(tmpdir))
        seconds = time.perf_counter() - t0
    for category in dict.fromkeys(c["category"] for c in cases):
        mine = [c for c in cases if c["category"] == category]
        print(f"{category}: {len(mine)} cases")
        for outcome, n in Counter(c["outcome"] for c in mine).most_common():
            print(f"  {n:4d}  {outcome}")
    defects = [c for c in cases if c["outcome"].startswith("DEFECT")]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"cases": len(cases), "defects": defects, "seconds": round(seconds, 1),
                                    "all": cases}, indent=1) + "\n")
    print(f"{len(cases)} cases, {len(defects)} defect(s) in {seconds:.0f} s; details in {args.out}")
    return 1 if defects else 0


if __name__ == "__main__":
    sys.exit(main_())
