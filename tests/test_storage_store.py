"""The study store itself (``storage/store.py``): a transaction is all or nothing, crashes and hot journals are
recovered, a full disk is named as one, concurrent writers are serialised, files that are not stores are
refused.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from storage_testing import ROOT
from storage_testing import log_rows as _rows
from storage_testing import record_rows as _record_rows
from storage_testing import store_fingerprint as _fingerprint

from bots_engine import storage
from bots_engine.cli import main
from bots_engine.config import StudyConfig
from bots_engine.storage.ingest import LogSpec, read_table, validate
from bots_engine.storage.lifecycle import _recorded_round, _study_at
from bots_engine.storage.store import SCHEMA_VERSION, RecordedRound, StoreError, StudyStore, safe_file_name
from bots_engine.study.core import Study
from bots_engine.study.simulated import simulated_rounds


# ----------------------------------------------------------------------------- transactions: all or nothing
def test_exception_inside_the_record_transaction_leaves_the_store_unchanged(db, monkeypatch):
    before = _fingerprint(db)

    def boom(*args, **kwargs):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(StudyStore, "_write_snapshot", staticmethod(boom))  # after the observations are inserted
    with pytest.raises(RuntimeError, match="disk on fire"):
        _record_rows(db, _rows(range(4)))
    assert _fingerprint(db) == before
    monkeypatch.undo()
    assert _record_rows(db, _rows(range(4))).status == "recorded"


def test_exception_inside_the_propose_transaction_leaves_the_store_unchanged(db, tmp_path, monkeypatch):
    assert _record_rows(db, _rows(range(4))).status == "recorded"
    before = _fingerprint(db)
    calls = []

    def boom(c, kind, round_index, message):
        calls.append(kind)
        raise KeyboardInterrupt  # even an interrupt rolls back

    monkeypatch.setattr(StudyStore, "_event", staticmethod(boom))
    with pytest.raises(KeyboardInterrupt):
        storage.next_round(db, tmp_path / "r1")
    assert calls == ["propose"] and _fingerprint(db) == before
    monkeypatch.undo()
    assert storage.next_round(db, tmp_path / "r1").round_index == 1


def test_replace_refused_when_a_later_round_was_recorded_meanwhile(db, tmp_path):
    assert _record_rows(db, _rows(range(4))).status == "recorded"
    storage.next_round(db, tmp_path / "r1")
    assert _record_rows(db, _rows(range(4, 8))).status == "recorded"
    before = _fingerprint(db)
    with StudyStore.open(db) as store:  # a replace of round 0 checked before round 1 was recorded
        rec = RecordedRound(0, "late.csv", "0" * 64, b"", [], [], {})
        with pytest.raises(StoreError, match="round 1 was recorded while round 0 was being replaced"):
            store.record_round(rec, replace=True)
    assert _fingerprint(db) == before


def test_a_round_changed_by_another_writer_is_not_overwritten(db):
    assert _record_rows(db, _rows(range(4))).status == "recorded"
    before = _fingerprint(db)
    with StudyStore.open(db) as store:  # a second writer that read the round as still pending
        rec = RecordedRound(0, "late.csv", "0" * 64, b"", [], [], {})
        with pytest.raises(StoreError, match="round 0 changed while the log was being recorded"):
            store.record_round(rec, replace=False)
    assert _fingerprint(db) == before


def test_the_same_log_recorded_twice_at_once_is_recorded_once(study, tmp_path):
    files = storage.next_round(study, tmp_path / "r")
    copy = tmp_path / "copy.db"
    shutil.copyfile(study, copy)
    storage.simulate_round(copy)
    log = (copy.parent / f"{copy.name}.logs" / f"round_{files.round_index}.csv").read_bytes()
    results = []
    threads = [threading.Thread(target=lambda: results.append(storage.record(study, log, source_name="same.csv")))
               for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    statuses = sorted(r.status for r in results)
    assert statuses == ["recorded", "unchanged"], [r.message for r in results]
    loser = next(r for r in results if r.status == "unchanged")
    assert "different" not in loser.message


def test_a_busy_study_says_so(study):
    hold = threading.Event()

    def writer():
        c = sqlite3.connect(study, isolation_level=None)
        c.execute("BEGIN EXCLUSIVE")
        hold.wait(20)
        c.execute("ROLLBACK")
        c.close()

    t = threading.Thread(target=writer)
    t.start()
    time.sleep(0.3)
    t0 = time.perf_counter()
    try:
        with pytest.raises(StoreError, match="the study is busy"):
            storage.status(study)
        assert time.perf_counter() - t0 < 15
    finally:
        hold.set()
        t.join()


# ----------------------------------------------------------------------------- crashes during a write
def _leave_hot_journal(db: Path) -> None:
    """A writer killed in the middle of its commit: the database file half-written, its rollback journal left behind."""
    code = (f"import sqlite3, os, signal\nc = sqlite3.connect({str(db)!r}, isolation_level=None)\n"
            "c.execute('PRAGMA cache_size = 1')\nc.execute('BEGIN IMMEDIATE')\n"
            "c.execute('UPDATE observations SET reward = reward + 1')\nc.execute('UPDATE assignments SET beta_1 = 7')\n"
            "os.kill(os.getpid(), signal.SIGKILL)\n")
    subprocess.run([sys.executable, "-c", code], check=False)
    journal = db.with_name(db.name + "-journal")
    assert journal.exists() and journal.stat().st_size > 0, "no hot journal was left"


def test_reads_recover_an_interrupted_write(study, tmp_path, capsys):
    before = _fingerprint_after_recovery_reference(study, tmp_path)
    _leave_hot_journal(study)
    with pytest.raises(sqlite3.OperationalError, match="readonly"):  # what a read-only open used to hit
        sqlite3.connect(study.resolve().as_uri() + "?mode=ro", uri=True).execute("SELECT * FROM meta").fetchall()
    assert main(["study", "status", "--db", str(study)]) == 0
    out = capsys.readouterr().out
    assert "an interrupted write was rolled back" in out and "audit trail: verified" in out
    assert not study.with_name(study.name + "-journal").exists()
    assert _fingerprint(study) == before  # exactly the store as it was before the interrupted write
    assert main(["study", "export", "--db", str(study), "--out", str(tmp_path / "exp")]) == 0
    storage.next_round(study, tmp_path / "round")
    assert storage.simulate_round(study).status == "recorded"


def _fingerprint_after_recovery_reference(db: Path, tmp: Path) -> str:
    copy = tmp / "reference.db"
    shutil.copyfile(db, copy)
    return _fingerprint(copy)


def test_status_of_a_hot_journal_on_a_read_only_file_says_why(study):
    _leave_hot_journal(study)
    os.chmod(study, 0o444)
    try:
        if os.access(study, os.W_OK):  # root ignores the mode: nothing to test here
            pytest.skip("running as root: a read-only file mode does not stop writes")
        with pytest.raises(StoreError, match="interrupted write must be rolled back"):
            storage.status(study)
    finally:
        os.chmod(study, 0o644)


def test_killed_writes_leave_the_store_old_or_new_and_the_study_unchanged(tmp_path, tiny_config):
    """kill -9 at seeded random moments of next / simulate-round; after each the store is whole and the study goes on
    to exactly the study that was never killed."""
    db = tmp_path / "k.db"
    storage.create_study(tiny_config, db)
    rng = np.random.default_rng(7)
    kills = 0
    for _ in range(40):
        with StudyStore.open(db, readonly=True) as store:
            recorded = sum(r.status == "recorded" for r in store.rounds())
            pending = store.pending_round()
        if recorded == tiny_config.schedule.num_rounds:
            break
        cmd = "simulate-round" if pending is not None else "next"
        args = [sys.executable, "-m", "bots_engine.cli", "study", cmd, "--db", str(db)] + (
            ["--out", str(tmp_path / "o")] if cmd == "next" else [])
        proc = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        if kills < 6:
            time.sleep(float(rng.uniform(1.5, 3.5)))  # interpreter start and imports take ~2 s: kill around the work
            if proc.poll() is None:
                proc.send_signal(signal.SIGKILL)
                kills += 1
        proc.wait(timeout=120)
        with sqlite3.connect(db) as c:
            assert c.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        with StudyStore.open(db, readonly=True) as store:  # reads work, and the store is old or new, never half
            now = sum(r.status == "recorded" for r in store.rounds())
            assert now in (recorded, recorded + 1)
            assert store.verify(full=True).ok
    else:
        pytest.fail("the study did not complete")
    assert kills >= 1
    reference = np.concatenate([r.returns for r in simulated_rounds(Study(tiny_config))])
    with StudyStore.open(db, readonly=True) as store:
        returns = dict(store.query("SELECT slot, return_value FROM returns"))
    np.testing.assert_array_equal([returns[s] for s in range(reference.size)], reference)


def test_a_killed_study_new_leaves_nothing_in_the_way(tmp_path, tiny_config, monkeypatch):
    db = tmp_path / "new.db"

    def crash(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(StudyStore, "_write_schema", crash)
    with pytest.raises(KeyboardInterrupt):
        storage.create_study(tiny_config, db)
    monkeypatch.undo()
    assert not db.exists() and not list(tmp_path.iterdir())
    (tmp_path / ".new.db.999.creating").write_bytes(b"")  # what a kill -9 of another creation leaves
    storage.create_study(tiny_config, db)
    assert storage.status(db)["verified"]


# ----------------------------------------------------------------------------- a full disk
def _record_inputs(study: Path, tmp: Path) -> Path:
    """The store with round 2 proposed, and round 2's log simulated on a copy (what a site would hand in)."""
    storage.next_round(study, tmp / "r")
    copy = tmp / "copy" / study.name
    copy.parent.mkdir()
    shutil.copyfile(study, copy)
    rep = storage.simulate_round(copy)
    return copy.parent / f"{copy.name}.logs" / f"round_{rep.round_index}.csv"


def test_a_full_database_is_the_disk_is_full_and_nothing_changes(study, tmp_path):
    """A real SQLITE_FULL (the file may not grow: ``PRAGMA max_page_count``) inside a write: one message, no damage."""
    log = _record_inputs(study, tmp_path)
    before = _fingerprint(study)
    with StudyStore.open(study) as store:
        pages = store.conn.execute("PRAGMA page_count").fetchone()[0]
        store.conn.execute(f"PRAGMA max_page_count = {pages}")
        info = store.study()
        proposal = store.proposal(2)
        spec = LogSpec.from_config(info.config)
        data = log.read_bytes()
        round_ = store.round(2)
        parsed, _ = validate(read_table(data, spec)[0], spec, round_.slots)[:2]
        outcome = parsed.outcome(round_.slots, spec.episode_length)
        study_ = _study_at(store, info, 2)
        study_.tell(outcome, proposal=proposal)
        rec = _recorded_round(2, round_, parsed, outcome.returns, study_.state_dict(), data, "log.csv",
                              hashlib.sha256(data).hexdigest())
        with pytest.raises(StoreError) as err:
            store.record_round(rec, replace=False)
    message = str(err.value)
    assert message.startswith(f"{study}: the disk is full") and "damaged" not in message
    assert "nothing was written" in message
    assert _fingerprint(study) == before
    assert storage.verify(study)["ok"]


def _can_mount_a_tmpfs() -> bool:
    if not sys.platform.startswith("linux") or shutil.which("unshare") is None:
        return False
    probe = subprocess.run(["unshare", "--user", "--map-root-user", "--mount", "sh", "-c",
                            "mount -t tmpfs -o size=64k tmpfs /mnt 2>/dev/null || mount -t tmpfs -o size=64k tmpfs "
                            "/tmp"], capture_output=True, timeout=30)
    return probe.returncode == 0


@pytest.mark.skipif(not _can_mount_a_tmpfs(), reason="needs a user namespace to mount a tiny tmpfs (Linux)")
def test_study_commands_on_a_full_tmpfs_say_the_disk_is_full(study, tmp_path):
    """A real full file system: a 2 MB tmpfs (in a user and mount namespace), filled up, then record / next / new."""
    log = _record_inputs(study, tmp_path)
    pending = tmp_path / "pending.db"  # round 2 proposed, its log not recorded
    shutil.copyfile(study, pending)
    script = f"""
set -u
M={tmp_path}/mnt; mkdir -p $M; mount -t tmpfs -o size=2m tmpfs $M || exit 97
cp {pending} $M/s.db; sha256sum $M/s.db > $M/../before.txt
dd if=/dev/zero of=$M/fill bs=1k 2>/dev/null
{sys.executable} -m bots_engine.cli study record --db $M/s.db {log} > {tmp_path}/record.out 2>&1; echo $? >> {tmp_path}/record.out
{sys.executable} -m bots_engine.cli study new {ROOT}/presets/default.toml --db $M/new.db > {tmp_path}/new.out 2>&1
echo $? >> {tmp_path}/new.out; ls -a $M > {tmp_path}/ls.out
sha256sum $M/s.db > {tmp_path}/after.txt
rm $M/fill; {sys.executable} -m bots_engine.cli study verify --db $M/s.db > {tmp_path}/verify.out 2>&1
"""
    done = subprocess.run(["unshare", "--user", "--map-root-user", "--mount", "bash", "-c", script], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    record_out = (tmp_path / "record.out").read_text()
    assert "the disk is full" in record_out and "damaged" not in record_out and record_out.strip().endswith("2")
    new_out = (tmp_path / "new.out").read_text()
    assert "new.db: the disk is full" in new_out and "no study was created" in new_out, new_out
    assert "new.db" not in (tmp_path / "ls.out").read_text().split()  # nothing left behind
    assert (tmp_path / "before.txt").read_text() == (tmp_path / "after.txt").read_text()
    assert "verified:" in (tmp_path / "verify.out").read_text()


def test_a_file_size_limit_is_a_disk_message_not_damage(study, tmp_path):
    """RLIMIT_FSIZE (SIGXFSZ ignored): SQLite's write fails (EFBIG: "disk I/O error"); the store is as it was."""
    log = _record_inputs(study, tmp_path)
    before = _fingerprint(study)
    code = ("import resource, signal, sys\nsignal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
            f"resource.setrlimit(resource.RLIMIT_FSIZE, ({study.stat().st_size + 100}, {study.stat().st_size + 100}))\n"
            "from bots_engine.cli import main\n"
            f"sys.exit(main(['study', 'record', '--db', {str(study)!r}, {str(log)!r}]))\n")
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    assert f"{study}: the disk" in done.stderr and "damaged" not in done.stderr and "Traceback" not in done.stderr
    assert _fingerprint(study) == before
    assert storage.verify(study)["ok"]


# ----------------------------------------------------------------------------- not a store, newer schema, file names
def test_files_that_are_not_study_stores_are_refused(tmp_path, capsys):
    from bots_engine.cli import main

    junk = tmp_path / "junk.db"
    junk.write_bytes(np.random.default_rng(0).bytes(4096))
    other = tmp_path / "other.db"
    with sqlite3.connect(other) as conn:
        conn.execute("CREATE TABLE t (x)")
    conn.close()
    empty = tmp_path / "empty.db"
    empty.write_bytes(b"")
    cases = [(junk, "not a BOTS study store (not an SQLite database"),
             (other, "not a BOTS study store (an SQLite database of another application"),
             (empty, "not a BOTS study store (an empty file"),
             (tmp_path / "missing.db", "file does not exist"),
             (tmp_path, "is a folder")]
    for path, message in cases:
        with pytest.raises(StoreError) as info:
            StudyStore.open(path)
        assert str(path) in str(info.value) and message in str(info.value)
    assert main(["study", "status", "--db", str(junk)]) == 2
    assert "not a BOTS study store" in capsys.readouterr().err
    with pytest.raises(StoreError, match="already exists"):
        StudyStore.create(junk, StudyConfig())


def test_newer_schema_is_refused(tmp_path, tiny_config):
    path = tmp_path / "s.db"
    storage.create_study(tiny_config, path)
    with StudyStore.open(path) as store:
        assert store.query("SELECT value FROM meta WHERE key = 'schema_version'") == [(str(SCHEMA_VERSION),)]
        store.conn.execute("UPDATE meta SET value = ? WHERE key = 'schema_version'", (str(SCHEMA_VERSION + 1),))
    with pytest.raises(StoreError, match=rf"{path.name}: written with store schema version {SCHEMA_VERSION + 1}.*"
                                         "upgrade bots-engine"):
        StudyStore.open(path)


@pytest.mark.parametrize("name, safe", [("../../etc/passwd", "passwd"), ("..\\..\\win.ini", "win.ini"),
                                        ("/abs/log.csv", "log.csv"), ("..", "log.csv"), (".hidden.csv", "hidden.csv"),
                                        ("round 1 (final).csv", "round_1__final_.csv"), ("", "log.csv"),
                                        ("a/b/../../../c.csv", "c.csv"), ("ünï.csv", "_n_.csv")])
def test_safe_file_name(name, safe):
    assert safe_file_name(name) == safe
