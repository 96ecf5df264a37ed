"""Schema migration is a command of its own (``bots study migrate``), and verify finds what no event covers.

Issue 21, item 4: an ordinary write never upgrades a file; ``migrate`` checks an old file against its
own stored logs first and refuses one that does not hold together (a schema-2 study with its audit
chain dropped and the version set back, to launder an edit, among them); the upgrade is an audit
event. And the quiet paths: an event deleted, a round's record removed while its rows stay, a study
state of a round that is not recorded - all found by ``verify`` and refused for writing.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import sqlite3
from pathlib import Path

import pytest
from storage_testing import file_fingerprint as _sha
from storage_testing import run_sql as _sql
from storage_testing import strip_members

from bots_engine import storage
from bots_engine.cli import main
from bots_engine.storage.store import SCHEMA_VERSION, StoreError, StudyStore


@pytest.fixture
def recorded(rehearsed_base) -> Path:
    """The tiny study (see conftest) with rounds 0 (MRT) and 1 (Sobol) recorded by rehearsal; copy it before use."""
    return rehearsed_base


@pytest.fixture
def study(study_copy) -> Path:
    return study_copy


def _as_schema_1(db: Path, header: bool = True) -> None:
    """What a study file written before the audit chain looks like: no chain columns, schema version 1
    (``header``: in the SQLite header too, as bots-engine wrote it; without it, only the meta table is edited)."""
    strip_members(db)
    _sql(db, "DROP TABLE amendments", "ALTER TABLE events DROP COLUMN actor",
         *(f"ALTER TABLE events DROP COLUMN {col}" for col in ("source_id", "content_hash", "source_hash",
                                                              "chain_hash")),
         "UPDATE meta SET value = '1' WHERE key = 'schema_version'", *(["PRAGMA user_version = 1"] if header else []))


def _tables(db: Path, skip: tuple[str, ...] = ("events", "meta")) -> dict[str, list]:
    with sqlite3.connect(db) as c:
        names = [n for (n,) in c.execute("SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY name")]
        return {n: c.execute(f"SELECT * FROM {n} ORDER BY rowid").fetchall() for n in names if n not in skip}


def _run(capsys, *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


# ----------------------------------------------------------------------------- ordinary writes never migrate
@pytest.mark.parametrize("command", ["next", "simulate-round", "record"])
def test_an_old_file_is_refused_for_writing_and_left_byte_identical(study, tmp_path, capsys, command):
    log = tmp_path / "log.csv"
    if command != "next":  # a pending round and a log for it
        storage.next_round(study, tmp_path / "r")
        copy = tmp_path / "copy.db"
        shutil.copyfile(study, copy)
        shutil.copyfile(tmp_path / "copy.db.logs" / f"round_{storage.simulate_round(copy).round_index}.csv", log)
    _as_schema_1(study)
    before = _sha(study)
    args = {"next": ["--out", str(tmp_path / "out")], "simulate-round": [], "record": [str(log)]}[command]
    code, out, err = _run(capsys, "study", command, "--db", str(study), *args)
    assert code == 2 and "Traceback" not in err
    assert "written with store schema version 1" in err and f"bots study migrate --db {study}" in err
    assert "nothing was written" in err
    assert _sha(study) == before
    assert not (tmp_path / "out").exists()


def test_reads_of_an_old_file_work_and_say_the_schema_is_old(study, tmp_path, capsys):
    _as_schema_1(study)
    before = _sha(study)
    code, out, _ = _run(capsys, "study", "status", "--db", str(study))
    assert code == 0 and "NOT verified: written with store schema 1" in out
    assert f"next: upgrade the study file first with `bots study migrate --db {study}`" in out
    code, out, _ = _run(capsys, "study", "verify", "--db", str(study))
    assert code == 1 and "bots study migrate" in out
    code, _, err = _run(capsys, "study", "export", "--db", str(study), "--out", str(tmp_path / "exp"))
    assert code == 0 and "NOT verified" in err
    assert _sha(study) == before


# ----------------------------------------------------------------------------- the migrate command
def test_migrate_upgrades_an_old_file_in_one_checked_step_recorded_in_the_audit_trail(study, tmp_path, capsys):
    _as_schema_1(study)
    data_before = _tables(study)
    code, out, err = _run(capsys, "study", "migrate", "--db", str(study))
    assert code == 0, err
    assert f"{study}: migrated from store schema version 1 to {SCHEMA_VERSION}" in out and "verified" in out
    assert _tables(study) == {**data_before, "amendments": [], "members": []}  # only the events (hashed, one appended), meta and
    # the new, empty amendments table change
    with StudyStore.open(study, readonly=True) as store:
        assert store.version == SCHEMA_VERSION
        assert store.query("PRAGMA user_version") == [(SCHEMA_VERSION,)]
        kind, message = store.query("SELECT kind, message FROM events ORDER BY event_id DESC LIMIT 1")[0]
    assert kind == "migrate" and f"from schema version 1 to {SCHEMA_VERSION}" in message
    assert storage.verify(study)["ok"]
    storage.next_round(study, tmp_path / "r")  # and the study goes on
    assert storage.simulate_round(study).status == "recorded"
    assert storage.verify(study)["ok"]


def test_migrating_an_up_to_date_file_says_so_and_changes_nothing(study, capsys):
    before = _sha(study)
    code, out, _ = _run(capsys, "study", "migrate", "--db", str(study))
    assert code == 0 and f"already at store schema version {SCHEMA_VERSION}" in out and "not changed" in out
    assert _sha(study) == before
    _as_schema_1(study)
    assert _run(capsys, "study", "migrate", "--db", str(study))[0] == 0
    after = _sha(study)
    code, out, _ = _run(capsys, "study", "migrate", "--db", str(study))  # twice: the second is a no-op
    assert code == 0 and "already at store schema version" in out and _sha(study) == after


def test_migrate_of_an_up_to_date_but_altered_file_changes_nothing_and_says_it_is_not_verified(study, capsys):
    _sql(study, "UPDATE returns SET return_value = return_value + 1 WHERE slot = 0")
    before = _sha(study)
    code, out, _ = _run(capsys, "study", "migrate", "--db", str(study))
    assert code == 1 and "nothing to migrate" in out and "NOT verified" in out
    assert _sha(study) == before


def test_a_replaced_round_migrates(study, recorded, tmp_path):
    """An old file with a replaced log (the first log kept inactive) holds together and is upgraded."""
    rows = (recorded.parent / f"{recorded.name}.logs" / "round_1.csv").read_text().splitlines()
    header, cells = rows[0].split(","), rows[1].split(",")
    cells[header.index("reward")] = "123.25"
    log = tmp_path / "round1.csv"
    log.write_text("\n".join([rows[0], ",".join(cells), *rows[2:]]) + "\n")
    assert storage.record(study, log, replace=True, reason="re-export").status == "replaced"
    _as_schema_1(study)
    assert storage.migrate(study)["migrated"]
    assert storage.verify(study)["ok"]


# ----------------------------------------------------------------------------- laundering an edit through a downgrade
def test_a_dropped_chain_with_the_version_set_back_is_refused_not_migrated(study, tmp_path, capsys):
    """The issue's attack: edit, drop the chain columns, set schema_version = 1; then an ordinary simulate-round."""
    storage.next_round(study, tmp_path / "r")
    _sql(study, "UPDATE returns SET return_value = return_value + 100 WHERE slot = 0")
    _as_schema_1(study, header=False)
    before = _sha(study)
    code, _, err = _run(capsys, "study", "simulate-round", "--db", str(study))
    assert code == 2 and "bots study migrate" in err and _sha(study) == before  # never a silent migration
    code, _, err = _run(capsys, "study", "migrate", "--db", str(study))
    assert code == 2 and "not migrated" in err and f"SQLite header says schema version {SCHEMA_VERSION}" in err
    assert _sha(study) == before


EDITS = {  # each leaves a schema-1 file whose own data no longer agree; migrate names the first problem
    "an edited return": (["UPDATE returns SET return_value = return_value + 100 WHERE slot = 0"],
                         "round 0: its returns are not the ones its stored log 'round_0.csv' gives"),
    "an edited observation": (["UPDATE observations SET reward = reward + 1 WHERE rowid = 3"],
                              "round 0: its observations are not the rows of its stored log 'round_0.csv'"),
    "an edited study state": (["UPDATE snapshots SET state_json = json_set(state_json, '$.Y[0]', 1.5) "
                               "WHERE round_index = 1"], "round 1: the study state stored after it is not the one"),
    "an edited stored log": (["UPDATE sources SET content = CAST('participant,day' AS BLOB) WHERE round_index = 0"],
                             "is not the file recorded"),
    "a log and its hash replaced": (
        ["UPDATE sources SET content = CAST('participant,day\n' AS BLOB), size_bytes = 16, sha256 = "
         f"'{hashlib.sha256(b'participant,day' + bytes([10])).hexdigest()}' WHERE round_index = 0"],
        "round 0: its stored log 'round_0.csv' is no longer a usable decision log"),
    "an edited assignment": (["UPDATE assignments SET beta_1 = beta_1 + 0.5 WHERE slot = 5"],
                             "round 1's assignments are not the ones its proposal gives"),
    "an edited prior": (["UPDATE priors SET prior_json = json_set(prior_json, '$.mean[0][0]', 9.0) WHERE prior_id = "
                         "(SELECT prior_id FROM rounds WHERE round_index = 1)"],
                        "round 1's prior is not the one its proposal carries"),
    "a deleted record event": (["DELETE FROM events WHERE kind = 'record' AND round_index = 1"],
                               "stored by no event"),
    "a migrate event (a chain removed after an upgrade)": (
        ["INSERT INTO events (time, kind, round_index, message) VALUES ('2027-01-01T00:00:00Z', 'migrate', NULL, 'x')"],
        "it has a `migrate` event"),
}


@pytest.mark.parametrize("edit", list(EDITS))
def test_migrate_refuses_an_old_file_that_does_not_hold_together(study, capsys, edit):
    statements, message = EDITS[edit]
    _as_schema_1(study)
    _sql(study, *statements)
    before = _sha(study)
    code, _, err = _run(capsys, "study", "migrate", "--db", str(study))
    assert code == 2 and "Traceback" not in err, err
    assert f"{study}: not migrated - the file does not hold together" in err and message in err, err
    assert "nothing was written" in err
    assert _sha(study) == before


def test_a_refused_migration_raises_a_store_error(study):
    _as_schema_1(study)
    _sql(study, "UPDATE returns SET return_value = 0 WHERE slot = 1")
    with pytest.raises(StoreError, match="not migrated"):
        storage.migrate(study)


# ----------------------------------------------------------------------------- the quiet paths (schema 2)
QUIET = {
    "the last event deleted": (["DELETE FROM events WHERE event_id = (SELECT MAX(event_id) FROM events)"],
                               "log source 2 (round 1) was stored by no event"),
    "the last record event deleted and its round set back to proposed": (
        ["DELETE FROM events WHERE event_id = (SELECT MAX(event_id) FROM events)",
         "UPDATE rounds SET status = 'proposed', recorded = NULL WHERE round_index = 1"],
        "log source 2 (round 1) was stored by no event"),
    "a round's record removed but its study state kept": (
        ["DELETE FROM events WHERE kind = 'record' AND round_index = 1",
         "DELETE FROM observations WHERE round_index = 1", "DELETE FROM returns WHERE round_index = 1",
         "DELETE FROM sources WHERE round_index = 1",
         "UPDATE rounds SET status = 'proposed', recorded = NULL WHERE round_index = 1"],
        "a study state is stored after round 1, which is not recorded"),
    "a round's status set back, its event and rows kept": (
        ["UPDATE rounds SET status = 'proposed', recorded = NULL WHERE round_index = 1"],
        "round 1 was recorded (event 6) but is marked 'proposed'"),
    "a whole round deleted, its prior left": (
        ["DELETE FROM events WHERE round_index = 1", "DELETE FROM observations WHERE round_index = 1",
         "DELETE FROM returns WHERE round_index = 1", "DELETE FROM snapshots WHERE round_index = 1",
         "DELETE FROM sources WHERE round_index = 1", "DELETE FROM assignments WHERE round_index = 1",
         "DELETE FROM rounds WHERE round_index = 1"], "1 prior(s) are used by no round"),
    "a study state at the wrong round": (
        ["UPDATE snapshots SET state_json = json_set(state_json, '$.round_index', 5) WHERE round_index = 1"],
        "the study state stored after round 1 is at round 5"),
    "an assignment of no round": (
        ["INSERT INTO assignments SELECT slot + 100, 7, phase, beta_0, beta_1, beta_2, beta_3, sigma_0, sigma_1, "
         "sigma_2, sigma_3, values_json, prior_id FROM assignments WHERE slot = 0"],
        "assignment(s) belong to no stored round"),
    "a proposal with no event": (
        ["INSERT INTO rounds SELECT 2, phase, size, 8, 'proposed', prior_id, proposal_json, created, NULL FROM rounds "
         "WHERE round_index = 1"], "round 2 has no propose event"),
}


@pytest.mark.parametrize("edit", list(QUIET))
def test_verify_finds_what_no_event_covers_and_writes_are_refused(study, tmp_path, capsys, edit):
    statements, message = QUIET[edit]
    _sql(study, "PRAGMA foreign_keys = OFF", *statements)
    before = _sha(study)
    with StudyStore.open(study, readonly=True) as store:  # the check every open makes (links and structure)
        assert not store.integrity.ok and any(message in p for p in store.integrity.problems), store.integrity
    code, out, _ = _run(capsys, "study", "verify", "--db", str(study))
    assert code == 1 and "NOT verified" in out, out
    code, _, err = _run(capsys, "study", "next", "--db", str(study), "--out", str(tmp_path / "o"))
    assert code == 2 and "does not verify" in err and "nothing was written" in err, err
    assert _sha(study) == before and not (tmp_path / "o").exists()


def test_a_consistent_truncation_of_the_tail_is_what_the_file_alone_cannot_show(study, tmp_path):
    """The documented limit (issue 20's outside anchor): remove round 1's record event with exactly the rows it wrote
    and restore its status - the file is then, table for table, the store as it was before that record."""
    earlier = tmp_path / "earlier.db"
    shutil.copyfile(study, earlier)
    _sql(earlier, "DELETE FROM events WHERE event_id = (SELECT MAX(event_id) FROM events)",
         "DELETE FROM observations WHERE round_index = 1", "DELETE FROM returns WHERE round_index = 1",
         "DELETE FROM snapshots WHERE round_index = 1", "DELETE FROM sources WHERE round_index = 1",
         "UPDATE rounds SET status = 'proposed', recorded = NULL WHERE round_index = 1")
    assert storage.verify(earlier)["ok"]  # indistinguishable from a store whose round 1 was never recorded ...
    with StudyStore.open(earlier, readonly=True) as store:
        head = store.query("SELECT COUNT(*), (SELECT chain_hash FROM events ORDER BY event_id DESC LIMIT 1) FROM "
                           "events")[0]
    with StudyStore.open(study, readonly=True) as store:
        anchor = store.query("SELECT COUNT(*), (SELECT chain_hash FROM events ORDER BY event_id DESC LIMIT 1) FROM "
                             "events")[0]
    assert head != anchor  # ... except against the chain head kept outside the file


def test_the_verify_docstring_states_the_limit():
    from bots_engine.storage import audit

    doc = " ".join(audit.verify.__doc__.split())
    assert "consistent truncation" in doc and "outside" in doc and "issue 20" in doc


def test_export_manifest_of_a_migrated_study_names_the_migration(study, tmp_path):
    _as_schema_1(study)
    storage.migrate(study)
    storage.export(study, tmp_path / "exp")
    events = (tmp_path / "exp" / "bundle" / "events.csv").read_text()
    assert "migrate" in events and f"from schema version 1 to {SCHEMA_VERSION}" in events
    manifest = json.loads((tmp_path / "exp" / "bundle" / "manifest.json").read_text())
    assert manifest  # the export of a migrated study works and carries its audit check
