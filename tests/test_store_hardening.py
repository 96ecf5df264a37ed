"""A study store a trial can rely on: crashes, thread counts, damaged and hostile files, planted links, bad input."""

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

from bots_engine import storage
from bots_engine.cli import main
from bots_engine.config import StudyConfig
from bots_engine.storage.ingest import LogSpec, read_table, validate
from bots_engine.storage.lifecycle import _recorded_round, _study_at
from bots_engine.storage.store import StoreError, StudyStore
from bots_engine.study.core import Study
from bots_engine.study.simulated import simulated_rounds

ROOT = Path(__file__).resolve().parent.parent
SUBCOMMANDS = [["status"], ["export", "--out", "{tmp}/export"], ["next", "--out", "{tmp}/next"], ["simulate-round"],
               ["verify"]]


def _fingerprint(db: Path) -> str:
    """The store's bytes: a read must not change a single one."""
    return hashlib.sha256(db.read_bytes()).hexdigest()


@pytest.fixture
def study(tmp_path, tiny_config) -> Path:
    """A tiny study with rounds 0 (MRT) and 1 (Sobol) recorded by rehearsal."""
    db = tmp_path / "s.db"
    storage.create_study(tiny_config, db)
    for _ in range(2):
        storage.next_round(db, tmp_path / "round")
        assert storage.simulate_round(db).status == "recorded"
    return db


def _bots(*args: str, env: dict | None = None, timeout: int = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "bots_engine.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, **(env or {})})


# ----------------------------------------------------------------------------- 1. crashes during a write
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


# ----------------------------------------------------------------------------- 2. proposals on any machine
def test_the_next_proposal_is_the_same_under_any_thread_count(study, tmp_path):
    outputs = []
    for threads in ("1", "2", "4"):
        copy = tmp_path / f"t{threads}.db"
        shutil.copyfile(study, copy)
        env = {"OMP_NUM_THREADS": threads, "MKL_NUM_THREADS": threads, "OPENBLAS_NUM_THREADS": threads}
        done = _bots("study", "next", "--db", str(copy), "--out", str(tmp_path / f"n{threads}"), env=env)
        assert done.returncode == 0, done.stderr
        outputs.append((tmp_path / f"n{threads}" / "assignments.csv").read_bytes())
    assert outputs[0] == outputs[1] == outputs[2]
    # and the same as the simulated study computes in memory (bots run)
    with StudyStore.open(tmp_path / "t1.db", readonly=True) as store:
        stored = store.proposal(2)
    cfg = StudyConfig.from_json(StudyStore.open(study, readonly=True).study().config.to_json())
    rounds = list(simulated_rounds(Study(cfg)))
    np.testing.assert_array_equal(stored.values, rounds[2].proposal.values)


# ----------------------------------------------------------------------------- 3. damaged and altered stores
DAMAGE = {
    "undecodable config": "UPDATE study SET config_toml = CAST(x'ff00fe' AS TEXT)",
    "a renamed column": "ALTER TABLE rounds RENAME COLUMN recorded TO recorded_at",
    "an extra column": "ALTER TABLE observations ADD COLUMN note TEXT",
    "broken proposal JSON": "UPDATE rounds SET proposal_json = '{not json' WHERE round_index = 1",
    "proposal JSON of the wrong shape": "UPDATE rounds SET proposal_json = '[1, 2]' WHERE round_index = 1",
    "a missing snapshot": "DELETE FROM snapshots WHERE round_index = 1",
    "a trigger": "CREATE TRIGGER t AFTER INSERT ON observations BEGIN DELETE FROM observations; END",
    "a view": "CREATE VIEW v AS SELECT * FROM returns",
    "text in a numeric column": "UPDATE observations SET reward = 'lots' WHERE rowid = 1",
    "a deleted assignment": "DELETE FROM assignments WHERE slot = 5",
    "an edited schedule": "UPDATE study SET config_json = json_set(config_json, '$.schedule.batch_sizes[1]', 9)",
    "an edited event": "UPDATE events SET message = 'nothing happened' WHERE kind = 'propose'",
    "a deleted event": "DELETE FROM events WHERE kind = 'record' AND round_index = 0",
    "an edited return": "UPDATE returns SET return_value = return_value + 100 WHERE slot = 0",
}


@pytest.mark.parametrize("damage", list(DAMAGE))
def test_damaged_or_altered_stores_are_one_clear_message_on_every_subcommand(study, tmp_path, capsys, damage):
    with sqlite3.connect(study) as c:
        c.executescript(DAMAGE[damage] + ";")
    before = _fingerprint(study)
    for sub in SUBCOMMANDS:
        args = ["study", sub[0], "--db", str(study)] + [a.format(tmp=tmp_path) for a in sub[1:]]
        code = main(args)
        out = capsys.readouterr()
        assert "Traceback" not in out.err + out.out, (damage, sub)
        if sub[0] == "verify" and code == 1:  # the check itself: the first broken link, on stdout
            assert "NOT verified" in out.out, (damage, out)
        elif code != 0:
            assert str(study) in out.err or "study store" in out.err, (damage, sub, out.err)
        else:  # a read that worked says the store does not verify, and nothing was written
            assert sub[0] in ("status", "export") and "NOT verified" in out.out + out.err, (damage, sub, out)
    assert _fingerprint(study) == before  # no subcommand wrote to a damaged store
    assert main(["study", "verify", "--db", str(study)]) != 0
    manifest = tmp_path / "export" / "bundle" / "manifest.json"
    if manifest.exists():  # an export of a readable but altered store carries the failed check with it
        assert "NOT verified" in manifest.read_text()


@pytest.mark.parametrize("damage", ["a deleted assignment", "an edited return", "an edited event",
                                    "proposal JSON of the wrong shape"])
def test_a_pending_proposal_is_not_handed_out_from_an_altered_store(study, tmp_path, capsys, damage):
    """``next`` with a round already proposed writes no file; it used to re-emit the stored assignments unchecked."""
    storage.next_round(study, tmp_path / "first")
    with sqlite3.connect(study) as c:
        c.executescript(DAMAGE[damage] + ";")
    before = _fingerprint(study)
    assert main(["study", "next", "--db", str(study), "--out", str(tmp_path / "again")]) == 2
    err = capsys.readouterr().err
    assert str(study) in err and "does not verify" in err and "Traceback" not in err
    assert not (tmp_path / "again").exists() and _fingerprint(study) == before


def test_a_malformed_file_is_a_message(tmp_path, study, capsys):
    data = bytearray(study.read_bytes())
    data[4096:8192] = os.urandom(4096)  # a page of garbage in the middle
    bad = tmp_path / "bad.db"
    bad.write_bytes(bytes(data))
    for sub in SUBCOMMANDS:
        args = ["study", sub[0], "--db", str(bad)] + [a.format(tmp=tmp_path) for a in sub[1:]]
        assert main(args) == 2
        err = capsys.readouterr().err
        assert "Traceback" not in err and str(bad) in err


def test_verify_names_the_first_broken_link(study, capsys):
    assert main(["study", "verify", "--db", str(study)]) == 0
    assert "verified" in capsys.readouterr().out
    with sqlite3.connect(study) as c:
        c.execute("UPDATE returns SET return_value = 0 WHERE slot = 2")
    assert main(["study", "verify", "--db", str(study)]) == 1
    out = capsys.readouterr().out
    assert "NOT verified" in out and "record round 0" in out
    st = storage.status(study)
    assert not st["verified"] and "NOT verified" in st["audit"]
    with pytest.raises(StoreError, match="audit trail does not verify"):  # and it is never written to
        storage.next_round(study, study.parent / "x")


def test_a_trigger_cannot_make_record_report_success(study, tmp_path):
    with sqlite3.connect(study) as c:
        c.execute("CREATE TRIGGER eat AFTER INSERT ON observations BEGIN DELETE FROM observations WHERE rowid = "
                  "new.rowid; END")
    with pytest.raises(StoreError, match="trigger 'eat'"):
        storage.next_round(study, tmp_path / "r")


def test_a_schema_1_store_is_never_upgraded_by_an_ordinary_write(study, tmp_path, capsys):
    """A store written before the audit chain: readable, reported unverified, refused for writing until `migrate`."""
    with sqlite3.connect(study) as c:
        for col in ("source_id", "content_hash", "source_hash", "chain_hash"):
            c.execute(f"ALTER TABLE events DROP COLUMN {col}")
        c.execute("UPDATE meta SET value = '1' WHERE key = 'schema_version'")
        c.execute("PRAGMA user_version = 1")  # what bots-engine wrote into a schema-1 file's header
    st = storage.status(study)
    assert not st["verified"] and "schema 1" in st["audit"] and "bots study migrate" in st["next_step"]
    before = _fingerprint(study)
    with pytest.raises(StoreError, match="bots study migrate --db"):
        storage.next_round(study, tmp_path / "r")
    assert _fingerprint(study) == before
    assert main(["study", "migrate", "--db", str(study)]) == 0
    assert "migrated from store schema version 1 to 2" in capsys.readouterr().out
    storage.next_round(study, tmp_path / "r")
    st = storage.status(study)
    assert st["verified"], st["audit"]
    with StudyStore.open(study, readonly=True) as store:
        kinds = [k for (k,) in store.query("SELECT kind FROM events ORDER BY event_id")]
    assert kinds[-2:] == ["migrate", "propose"]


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


# ----------------------------------------------------------------------------- 4./11. files that are not configs
@pytest.mark.parametrize("content, message", [
    ("[a]\nb = " + "[" * 100_000 + "]" * 100_000 + "\n", "nested too deeply"),
    (b"\xff\xfe\x00binary\x89PNG", "not UTF-8"),
    ("", "the file is empty"),
    (None, "is a folder"),
])
def test_files_that_are_not_configs(tmp_path, capsys, content, message):
    path = tmp_path / "c.toml"
    if content is None:
        path.mkdir()
    elif isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content, encoding="utf-8")
    for args in (["validate", str(path)], ["run", str(path), "--reps", "1"],
                 ["study", "new", str(path), "--db", str(tmp_path / "n.db")]):
        assert main(args) == 2, args
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err, (args, err)
    assert not (tmp_path / "n.db").exists()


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


# ----------------------------------------------------------------------------- 5. a config that validates runs
VALIDATED_BUT_CRASHED = {
    "baselines.dqn.hidden_sizes": {"baselines": {"dqn": {"hidden_sizes": [-1]}}},
    "baselines.dqn.buffer_size": {"baselines": {"dqn": {"buffer_size": 10**12}}},
    "baselines.ppo.actor_hidden_sizes": {"baselines": {"ppo": {"actor_hidden_sizes": [10**9]}}},
    "policy.reward_noise_sd": {"policy": {"reward_noise_sd": 1e-300}},
    "dynamics.generic_reward": {"dynamics": {"generic_reward": 1e308}},
    "schedule.batch_sizes": {"schedule": {"batch_sizes": [1_000_000_000]}},
    "dynamics.day_one_hot": {"dynamics": {"day_one_hot": True}, "schedule": {"episode_length": 365}},
    "schedule.start_date": {"schedule": {"start_date": "9999-12-01"}},
    "schedule.batch_sizes ": {"schedule": {"batch_sizes": []}},
    # 998 BO rounds of 1000: valid sizes each, but a GP on a million points never finishes
    "schedule": {"schedule": {"batch_sizes": "R1000B1000", "mrt_size": 4, "sobol_size": 3, "episode_length": 8}},
}


@pytest.mark.parametrize("field", list(VALIDATED_BUT_CRASHED))
def test_values_that_used_to_crash_a_run_are_refused_by_validation(tmp_path, capsys, field):
    import tomli_w

    path = tmp_path / "c.toml"
    path.write_text(tomli_w.dumps(VALIDATED_BUT_CRASHED[field]), encoding="utf-8")
    assert main(["validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert field.strip() in err and "Traceback" not in err


def test_workers_are_bounded(tiny_toml, capsys):
    assert main(["run", str(tiny_toml), "--reps", "1", "--workers", "-3"]) == 2
    assert "--workers: must be 1 or more" in capsys.readouterr().err
    from bots_engine.simulation.parallel import default_workers, map_in_processes

    spawned = []
    assert map_in_processes(spawned.append, [1], workers=40) == [None]  # one item: no pool of 40
    assert default_workers(40) <= (os.cpu_count() or 1)


# ----------------------------------------------------------------------------- 6. planted links
def test_a_planted_link_cannot_redirect_a_write(study, tmp_path):
    outside = tmp_path / "precious.txt"
    outside.write_text("keep me")
    out = tmp_path / "files"
    out.mkdir()
    (out / "assignments.csv.tmp").symlink_to(outside)  # the old temp-file name, planted
    storage.next_round(study, out)
    assert outside.read_text() == "keep me" and (out / "assignments.csv").is_file()
    (out / "prior.json").unlink()
    (out / "prior.json").symlink_to(outside)  # the target itself is a link: refused, the link's file untouched
    with pytest.raises(StoreError, match="symbolic link"):
        storage.next_round(study, out)
    assert outside.read_text() == "keep me"
    export = tmp_path / "export"
    (export / "bundle").mkdir(parents=True)
    (export / "rounds.csv").symlink_to(outside)
    with pytest.raises(StoreError, match="symbolic link"):
        storage.export(study, export)
    assert outside.read_text() == "keep me"


# ----------------------------------------------------------------------------- 9./10. decision logs
def _log_header() -> str:
    return "participant,day,C,H,D,action,probability,reward,disengaged\n"


def test_every_error_of_a_huge_bad_log_is_counted(study, tmp_path):
    storage.next_round(study, tmp_path / "r")
    rows = "".join(f"8,{d},x,0.1,0.1,9,,1,0\n" for d in range(100_001))  # errors: C, action, day (past day 9)
    report = storage.record(study, (_log_header() + rows).encode(), source_name="huge.csv")
    assert report.status == "rejected"
    assert report.error_count >= 3 * 100_001 - 10 and f"{report.error_count:,} problem(s)" in report.message
    assert "and " + f"{report.error_count - 50:,}" + " more error(s)" in report.format_errors(50)


@pytest.mark.parametrize("cell, column", [("８", "reward"), ("٠", "participant")])
def test_only_plain_ascii_digits_are_numbers(study, tmp_path, cell, column):
    pending = storage.next_round(study, tmp_path / "r")
    slot = pending.slots.start
    row = {"participant": str(slot), "day": "0", "C": "1", "H": "0.1", "D": "0.1", "action": "1", "probability": "",
           "reward": "12", "disengaged": "0"}
    row[column] = cell
    log = _log_header() + ",".join(row.values()) + "\n"
    report = storage.record(study, log.encode("utf-8"), source_name="digits.csv", allow_missing=True)
    assert report.status == "rejected"
    assert any(e.column == column and e.line == 2 for e in report.errors), report.errors


# ----------------------------------------------------------------------------- 12. the smaller ones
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


def test_export_of_a_bad_store_creates_nothing(tmp_path):
    bad = tmp_path / "bad.db"
    bad.write_text("not a database")
    assert main(["study", "export", "--db", str(bad), "--out", str(tmp_path / "out")]) == 2
    assert not (tmp_path / "out").exists()
