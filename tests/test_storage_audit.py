"""The audit chain and the schema checks (``storage/audit.py``): a damaged or altered store is one clear message
on every subcommand and is never written to; verify names the first broken link; a schema-1 store waits for
``bots study migrate``.
"""

from __future__ import annotations

import os
import sqlite3

import pytest
from storage_testing import file_fingerprint as _fingerprint

from bots_engine import storage
from bots_engine.cli import main
from bots_engine.storage.store import SCHEMA_VERSION, StoreError, StudyStore

# ----------------------------------------------------------------------------- damaged and altered stores
SUBCOMMANDS = [["status"], ["export", "--out", "{tmp}/export"], ["next", "--out", "{tmp}/next"], ["simulate-round"],
               ["verify"]]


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
    from storage_testing import strip_members

    strip_members(study)
    with sqlite3.connect(study) as c:
        c.execute("DROP TABLE amendments")
        for col in ("actor", "source_id", "content_hash", "source_hash", "chain_hash"):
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
    assert f"migrated from store schema version 1 to {SCHEMA_VERSION}" in capsys.readouterr().out
    storage.next_round(study, tmp_path / "r")
    st = storage.status(study)
    assert st["verified"], st["audit"]
    with StudyStore.open(study, readonly=True) as store:
        kinds = [k for (k,) in store.query("SELECT kind FROM events ORDER BY event_id")]
    assert kinds[-2:] == ["migrate", "propose"]


# ----------------------------------------------------------------------------- the anchor outside the file
def _rewrite_whole_chain(db, event_id: int = 1) -> None:
    """The attack the file alone cannot show: change an event (its time) and recompute every chain hash after it."""
    from bots_engine.storage import audit

    with sqlite3.connect(db) as c:
        c.execute("UPDATE events SET time = '2020-01-01T00:00:00Z' WHERE event_id = ?", (event_id,))
        previous = audit.GENESIS
        for eid, time, kind, rnd, msg, sid, content, src, actor in c.execute(
                "SELECT event_id, time, kind, round_index, message, source_id, content_hash, source_hash, actor "
                "FROM events ORDER BY event_id").fetchall():
            previous = audit.chain_link(previous, time, kind, rnd, msg, sid, content, src, actor)
            c.execute("UPDATE events SET chain_hash = ? WHERE event_id = ?", (previous, eid))


def test_a_rewrite_with_recomputed_hashes_passes_alone_and_fails_against_the_anchor(study_copy, capsys):
    anchor = storage.status(study_copy)["head"]
    events = int(anchor.split(":")[0])
    assert events >= 5 and storage.verify(study_copy, against=anchor)["ok"]
    _rewrite_whole_chain(study_copy)
    alone = storage.verify(study_copy)
    assert alone["ok"], alone  # the file alone cannot tell
    against = storage.verify(study_copy, against=anchor)
    assert not against["ok"] and "was rewritten since the anchor was taken" in against["summary"]
    assert main(["study", "verify", "--db", str(study_copy), "--against", anchor]) == 1
    assert "rewritten since the anchor" in capsys.readouterr().out


def test_a_cut_back_or_restored_older_file_fails_against_a_later_anchor(study_copy, tmp_path):
    import shutil

    older = tmp_path / "older.db"
    shutil.copyfile(study_copy, older)
    early = storage.status(study_copy)["head"]
    storage.next_round(study_copy, tmp_path / "r2")
    assert storage.simulate_round(study_copy).status == "recorded"
    late = storage.status(study_copy)["head"]
    assert late != early and int(late.split(":")[0]) > int(early.split(":")[0])
    assert storage.verify(study_copy, against=early)["ok"]  # the file has grown since: it extends the anchor
    assert "extends the anchor" in storage.verify(study_copy, against=early)["summary"]
    cut = storage.verify(older, against=late)
    assert storage.verify(older)["ok"] and not cut["ok"] and "its last events were removed since" in cut["summary"]


def test_every_write_appends_its_head_to_the_head_log_and_verify_reads_it(study_copy, tmp_path, monkeypatch, capsys):
    log = tmp_path / "heads.log"
    monkeypatch.setenv("BOTS_AUDIT_HEAD_LOG", str(log))
    assert main(["study", "next", "--db", str(study_copy), "--out", str(tmp_path / "r2")]) == 0
    out = capsys.readouterr().out
    head = storage.status(study_copy)["head"]
    assert f"audit head: {head}" in out
    assert main(["study", "simulate-round", "--db", str(study_copy)]) == 0
    lines = log.read_text(encoding="utf-8").splitlines()
    assert len(lines) == 2 and all(line.split("\t")[1] == str(study_copy.resolve()) for line in lines)
    assert lines[0].split("\t")[2] == head and lines[1].split("\t")[2] == storage.status(study_copy)["head"]
    assert main(["study", "verify", "--db", str(study_copy), "--against", str(log)]) == 0
    assert "extends the anchor" in capsys.readouterr().out
    _rewrite_whole_chain(study_copy)
    assert main(["study", "verify", "--db", str(study_copy), "--against", str(log)]) == 1
    # a malformed anchor is a message naming the form, not a verdict on the file
    assert main(["study", "verify", "--db", str(study_copy), "--against", "7:xyz"]) == 2
    assert "an anchor is <events>:<chain hash>" in capsys.readouterr().err
    with pytest.raises(ValueError, match="an anchor is"):
        storage.verify(study_copy, against="not-an-anchor")


def test_the_export_manifest_holds_the_head(study_copy, tmp_path):
    import json

    storage.export(study_copy, tmp_path / "out")
    manifest = json.loads((tmp_path / "out" / "bundle" / "manifest.json").read_text())
    assert manifest["audit_head"] == storage.status(study_copy)["head"]


# ----------------------------------------------------------------------------- who did what
def test_every_event_names_who_made_it_and_the_name_is_in_the_chain(tmp_path, monkeypatch, capsys):
    import csv
    import getpass
    import socket

    from conftest import TINY
    from storage_testing import log_csv, log_rows

    from bots_engine.config import StudyConfig

    monkeypatch.delenv("BOTS_ACTOR", raising=False)
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(StudyConfig.from_dict(TINY).to_toml(), encoding="utf-8")
    db = tmp_path / "s.db"
    assert main(["study", "new", str(cfg), "--db", str(db)]) == 0  # no --as: the operating-system user
    assert main(["study", "next", "--db", str(db), "--out", str(tmp_path / "r0"), "--as", "Dr Ada Lovelace"]) == 0
    log = tmp_path / "log.csv"
    log.write_bytes(log_csv(log_rows(range(StudyConfig.from_dict(TINY).schedule.mrt_size))))
    monkeypatch.setenv("BOTS_ACTOR", "coordinator@site-2")
    assert main(["study", "record", "--db", str(db), str(log)]) == 0
    events = storage.status(db)["events"]
    me = f"os user {getpass.getuser()} on {socket.gethostname()}"
    assert [e["actor"] for e in events] == [me, me, "Dr Ada Lovelace", "coordinator@site-2"]
    assert [e["kind"] for e in events] == ["create", "member", "propose", "record"]  # the creator is its owner
    out = capsys.readouterr().out
    assert main(["study", "status", "--db", str(db)]) == 0
    assert "record round 0 by coordinator@site-2" in capsys.readouterr().out
    storage.export(db, tmp_path / "out")
    with open(tmp_path / "out" / "bundle" / "events.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["actor"] for r in rows] == [e["actor"] for e in events]
    # the actor is hashed into the chain: changing who did something breaks it
    assert storage.verify(db)["ok"]
    with sqlite3.connect(db) as c:
        c.execute("UPDATE events SET actor = 'someone else' WHERE kind = 'record'")
    broken = storage.verify(db)
    assert not broken["ok"] and "record round 0" in broken["summary"] and "chain breaks" in broken["summary"]
    assert main(["study", "status", "--db", str(db), "--as", "bad\nname"]) == 2
    assert "--as: who made a change is one line of plain text" in capsys.readouterr().err
    assert out  # the commands printed their results


def test_a_schema_3_file_migrates_and_its_earlier_events_say_unknown(study_copy, monkeypatch, capsys):
    from storage_testing import as_schema_3

    from bots_engine.storage.audit import UNKNOWN_ACTOR

    as_schema_3(study_copy)
    st = storage.status(study_copy)
    assert st["verified"] and "bots study migrate" in st["next_step"]
    assert {e["actor"] for e in st["events"]} == {UNKNOWN_ACTOR}
    with pytest.raises(StoreError, match="before audit events named who made them"):
        storage.next_round(study_copy, study_copy.parent / "r")
    monkeypatch.setenv("BOTS_ACTOR", "data manager")
    assert main(["study", "migrate", "--db", str(study_copy)]) == 0
    events = storage.status(study_copy)["events"]
    assert events[-1]["kind"] == "migrate" and events[-1]["actor"] == "data manager"
    assert "from schema version 3 to 5" in events[-1]["message"]
    assert {e["actor"] for e in events[:-1]} == {UNKNOWN_ACTOR}
    assert storage.verify(study_copy)["ok"]
    storage.next_round(study_copy, study_copy.parent / "r")  # writable again, and the new event names its actor
    assert storage.status(study_copy)["events"][-1]["actor"] == "data manager"
