"""Adopting a new remaining schedule or method between rounds: an audited amendment (issue 18, item 3).

The store changes only when the designer adopts; the rounds done stay as they happened; the change
is an ``adopt`` event in the audit chain, with its reason, who adopted it and the evidence; any edit
of it behind the store's back is found; a schema-2 file is upgraded by ``migrate`` only.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from storage_testing import file_fingerprint as _sha
from storage_testing import rehearsed_study
from storage_testing import run_sql as _sql

from bots_engine import storage
from bots_engine.cli import main
from bots_engine.config import ConfigError
from bots_engine.storage.amendment import adopt
from bots_engine.storage.store import SCHEMA_VERSION, StoreError, StudyStore


@pytest.fixture
def study(study_copy) -> Path:
    """The tiny study (MRT 4, Sobol 4, BO 3 + 3, TuRBO(qEI)) with rounds 0 and 1 recorded, copied for the test."""
    return study_copy


def _run(capsys, *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


# ----------------------------------------------------------------------------- adopting
def test_an_adopted_schedule_and_method_run_the_remaining_rounds_and_are_in_the_audit_trail(study, tmp_path):
    before = storage.status(study)
    assert before["schedule"] == "R4B3" and before["rounds_total"] == 4 and before["method"] == "turbo-qei"
    a = adopt(study, [6], "bots-budget", "  one larger   BO round ", "A. Statistician", {"replan": {"worlds": 3}})
    assert (a.amendment_id, a.from_round, a.reason, a.adopted_by) == (1, 2, "one larger BO round", "A. Statistician")
    assert a.change == "the remaining rounds 3, 3 become 6; the method TuRBO(qEI) becomes BOTS-Budget"
    st = storage.status(study)
    assert st["verified"], st["audit"]
    assert (st["rounds_total"], st["participants_budget"], st["method"]) == (3, 14, "bots-budget")
    assert st["amendments"] == [{"id": 1, "from_round": 2, "change": a.change, "reason": "one larger BO round",
                                 "adopted_by": "A. Statistician", "adopted": a.created, "schedule": "R3B6",
                                 "method": "bots-budget"}]
    assert "round 2 (bo, 6 participants)" in st["next_step"]
    with StudyStore.open(study, readonly=True) as store:
        info = store.study()
        assert info.created_config.optimiser.method == "turbo-qei"
        assert [info.config_at(i).optimiser.method for i in range(3)] == ["turbo-qei", "turbo-qei", "bots-budget"]
        kind, rnd, message, sid = store.query("SELECT kind, round_index, message, source_id FROM events "
                                              "ORDER BY event_id DESC LIMIT 1")[0]
        assert (kind, rnd, sid) == ("adopt", 2, 1) and "A. Statistician" in message and a.change in message
        assert store.study().amendments[0].evidence == {"replan": {"worlds": 3}}
        rounds_before = store.query("SELECT * FROM rounds")
    # the rounds done are untouched; the next round has the new size and method; the study completes
    files = storage.next_round(study, tmp_path / "r")
    assert (files.round_index, files.slots) == (2, range(8, 14))
    with StudyStore.open(study, readonly=True) as store:
        assert store.query("SELECT * FROM rounds WHERE round_index < 2") == rounds_before
    assert storage.simulate_round(study).status == "recorded"
    st = storage.status(study)
    assert st["complete"] and st["verified"] and [r["size"] for r in st["rounds"]] == [4, 4, 6]
    with StudyStore.open(study, readonly=True) as store:
        assert store.latest_state()["config"]["optimiser"]["method"] == "bots-budget"
    # the export carries the config in force, the one it was created with and every amendment
    out = tmp_path / "export"
    storage.export(study, out)
    amendments = json.loads((out / "bundle" / "amendments.json").read_text())
    assert [(x["from_round"], x["reason"], x["adopted_by"]) for x in amendments] == [(2, "one larger BO round",
                                                                                       "A. Statistician")]
    assert 'method = "bots-budget"' in (out / "bundle" / "config.toml").read_text()
    assert 'method = "turbo-qei"' in (out / "bundle" / "config.created.toml").read_text()
    assert "adopt" in (out / "bundle" / "events.csv").read_text()


def test_the_evidence_is_stored_as_strict_json(study):
    a = adopt(study, [6], None, "why", "me", {"se": float("nan"), "bands": [1.0, float("inf")]})
    assert a.evidence == {"se": None, "bands": [1.0, None]}
    assert storage.verify(study)["ok"]


def test_the_last_round_can_still_be_replaced_after_an_amendment(study):
    adopt(study, [2, 4], None, "smaller first BO round", "me")
    with StudyStore.open(study, readonly=True) as store:
        log = store.source_content(store.active_source(1).source_id)
    changed = log.replace(b"\n", b"\n", 1)  # the same rows; a different file name makes it a replacement
    report = storage.record(study, changed + b"\n", replace=True, source_name="round_1_corrected.csv",
                            reason="day 9 was missing")
    assert report.ok, report.message
    st = storage.status(study)
    assert st["verified"] and st["schedule"] == "R4[2,4]" and st["rounds_total"] == 4


@pytest.mark.parametrize("kwargs,error,message", [
    ({"schedule": [5]}, ConfigError, "schedule [5]: uses 5 participants; the study has 6 left"),
    ({"schedule": []}, ConfigError, "schedule: at least one round must remain"),
    ({"schedule": [0, 6]}, ConfigError, "1 to 200 rounds of 1 to 100000 participants each"),
    ({"method": "ppo"}, ConfigError, "a deep-RL baseline has no ask/tell form"),
    ({"method": "ts-update"}, ConfigError, "cannot take over from turbo-qei mid-study"),
    ({"method": "nope"}, ConfigError, "method:"),
    ({"reason": "  "}, ConfigError, "reason: say why the plan changes"),
    ({"adopted_by": ""}, ConfigError, "adopted_by: who adopts the change"),
    ({"schedule": [3, 3], "method": None}, ConfigError, "this is the plan already in force"),
    ({"space": "beta+sigma"}, ConfigError, "the parameter space can change only right after the MRT (from round 1); "
                                           "rounds 1..1 already have points in the beta space"),
    ({"space": "gamma"}, ConfigError, "space 'gamma': one of beta, beta+sigma, beta+sigma_a"),
])
def test_a_change_the_rules_refuse_names_the_field_and_writes_nothing(study, kwargs, error, message):
    args = {"schedule": [6], "method": None, "reason": "why", "adopted_by": "me", "space": None, **kwargs}
    before = _sha(study)
    with pytest.raises(error) as exc:
        adopt(study, args["schedule"], args["method"], args["reason"], args["adopted_by"], space=args["space"])
    assert message in "; ".join(exc.value.problems), exc.value.problems
    assert _sha(study) == before


def test_the_parameter_space_can_change_right_after_the_mrt(tmp_path):
    db = rehearsed_study(tmp_path, rounds=1)  # only the MRT recorded: no round has points in the space yet
    a = adopt(db, [4, 3, 3], None, "search a shared sigma too", "me", space="beta+sigma")
    assert a.change == "the parameter space beta becomes beta+sigma"
    storage.next_round(db, tmp_path / "r")
    with StudyStore.open(db, readonly=True) as store:
        values = json.loads(store.query("SELECT values_json FROM assignments WHERE round_index = 1 LIMIT 1")[0][0])
    assert set(values) == {"beta_1", "beta_2", "beta_3", "sigma"}
    storage.simulate_round(db)
    st = storage.status(db)
    assert st["space"] == "beta+sigma" and st["verified"] and st["amendments"][0]["change"] == a.change


def test_a_replan_after_bo_rounds_compares_with_ts_update_from_there_on(study):
    """TS(Update) is the reference of every candidate, also once the study's BO rounds have run (it cannot take
    over in the real study, but its simulated continuation is the comparison)."""
    from bots_engine.calibration.replan import parse_candidates, replan, study_point

    storage.next_round(study, study.parent / "r")
    storage.simulate_round(study)  # rounds 0-2 recorded: one BO round left
    point = study_point(study)
    assert point.next_round == 3 and point.participants_left == 3
    results = replan(point, parse_candidates(["3"], ["turbo-qei"]), [point.config.dynamics])
    doc = results[0].to_dict()
    assert doc["label"] == "TuRBO(qEI), rounds of 3" and np.isfinite(doc["gain_over_ts_update"]["mean"])


def test_adopting_is_refused_while_a_round_awaits_its_data_and_once_the_study_is_complete(study, tmp_path):
    storage.next_round(study, tmp_path / "r")
    before = _sha(study)
    with pytest.raises(StoreError, match="round 2 is proposed and awaiting its data; adopt a new schedule between"):
        adopt(study, [6], None, "why", "me")
    assert _sha(study) == before
    storage.simulate_round(study)
    storage.next_round(study, tmp_path / "r")
    storage.simulate_round(study)
    with pytest.raises(StoreError, match="the study is complete"):
        adopt(study, [6], None, "why", "me")


def test_a_round_proposed_meanwhile_refuses_the_amendment_under_the_write_lock(study, tmp_path):
    from bots_engine.storage.amendment import remaining_config

    with StudyStore.open(study) as store:
        new = remaining_config(store.study().config, 2, [6], "turbo-qei")
    storage.next_round(study, tmp_path / "r")  # another process proposed round 2
    before = _sha(study)
    with StudyStore.open(study) as store, pytest.raises(StoreError, match="only between rounds"):
        store.add_amendment(new, 2, "x", "why", None, "me")
    assert _sha(study) == before


# ----------------------------------------------------------------------------- edits behind the store's back
EDITS = {
    "the adopted configuration edited": ("UPDATE amendments SET config_json = replace(config_json, '6', '7')",
                                         "what it wrote has been changed since"),
    "the reason edited": ("UPDATE amendments SET reason = 'another reason'", "what it wrote has been changed since"),
    "the amendment removed": ("DELETE FROM amendments", "what it wrote has been changed since"),
    "an amendment added without its event": (
        "INSERT INTO amendments (from_round, config_json, config_toml, change, reason, adopted_by, created) "
        "SELECT from_round, config_json, config_toml, change, reason, adopted_by, created FROM amendments",
        "amendment 2 (from round 2) was adopted by no event"),
}


@pytest.mark.parametrize("edit", EDITS, ids=list(EDITS))
def test_an_edited_amendment_is_found_and_the_study_refuses_writing(study, tmp_path, edit):
    adopt(study, [6], None, "why", "me")
    sql, message = EDITS[edit]
    _sql(study, sql)
    report = storage.verify(study)
    assert not report["ok"] and message in report["summary"], report
    before = _sha(study)
    with pytest.raises(StoreError, match="does not verify"):
        storage.next_round(study, tmp_path / "r")
    assert _sha(study) == before


# ----------------------------------------------------------------------------- schema 2 -> 3
def _as_schema_2(db: Path, header: bool = True) -> None:
    from storage_testing import strip_actors

    strip_actors(db)  # written before schema 4: no actors in the events or their hashes
    _sql(db, "DROP TABLE amendments", "UPDATE meta SET value = '2' WHERE key = 'schema_version'",
         *(["PRAGMA user_version = 2"] if header else []))


def test_a_schema_2_file_is_read_verified_refused_for_writing_and_migrated(study, tmp_path, capsys):
    _as_schema_2(study)
    st = storage.status(study)
    assert st["verified"], st["audit"]  # its chain is checked as it is
    assert "bots study migrate" in st["next_step"] and st["amendments"] == []
    before = _sha(study)
    with pytest.raises(StoreError, match="before adopted schedule changes were stored.*bots study migrate --db"):
        storage.next_round(study, tmp_path / "r")
    with pytest.raises(StoreError, match="bots study migrate"):
        adopt(study, [6], None, "why", "me")
    assert _sha(study) == before
    code, out, err = _run(capsys, "study", "migrate", "--db", str(study))
    assert code == 0, err
    assert f"migrated from store schema version 2 to {SCHEMA_VERSION}" in out and "checked in full and goes on" in out
    with StudyStore.open(study, readonly=True) as store:
        assert store.version == SCHEMA_VERSION and store.query("SELECT COUNT(*) FROM amendments") == [(0,)]
        kind, message = store.query("SELECT kind, message FROM events ORDER BY event_id DESC LIMIT 1")[0]
    assert kind == "migrate" and f"from schema version 2 to {SCHEMA_VERSION}" in message
    adopt(study, [6], None, "why", "me")
    assert storage.verify(study)["ok"]


def test_an_amended_study_set_back_to_schema_2_is_refused_not_migrated(study, capsys):
    adopt(study, [6], None, "why", "me")
    _as_schema_2(study)
    assert not storage.verify(study)["ok"]  # an adopt event whose amendments table is gone
    before = _sha(study)
    code, _, err = _run(capsys, "study", "migrate", "--db", str(study))
    assert code == 2 and "not migrated" in err and "it has an `adopt` event" in err, err
    assert _sha(study) == before


def test_a_schema_2_file_whose_chain_does_not_hold_is_not_migrated(study, capsys):
    _as_schema_2(study)
    _sql(study, "UPDATE returns SET return_value = return_value + 1 WHERE slot = 0")
    before = _sha(study)
    code, _, err = _run(capsys, "study", "migrate", "--db", str(study))
    assert code == 2 and "not migrated - the file does not hold together" in err, err
    assert _sha(study) == before


# ----------------------------------------------------------------------------- the command line
def test_bots_study_adopt_from_the_command_line(study, tmp_path, capsys):
    evidence = tmp_path / "replan.json"
    evidence.write_text(json.dumps({"candidates": [{"schedule": [6], "method": "turbo-qei"}]}))
    code, out, err = _run(capsys, "study", "adopt", "--db", str(study), "--schedule", "6", "--reason",
                          "one larger round", "--by", "trial statistician", "--evidence", str(evidence))
    assert code == 0, err
    assert "amendment 1 adopted from round 2: the remaining rounds 3, 3 become 6 (by trial statistician)" in out
    assert f"bots study next --db {study}" in out
    code, out, _ = _run(capsys, "study", "status", "--db", str(study))
    assert code == 0 and "amendment 1 from round 2" in out and "one larger round" in out
    with StudyStore.open(study, readonly=True) as store:
        assert store.study().amendments[0].evidence == json.loads(evidence.read_text())
    before = _sha(study)
    for args, message in [(["--schedule", "a,b", "--reason", "x"], "--schedule 'a,b': give the remaining rounds"),
                          (["--schedule", "6", "--reason", "x", "--evidence", str(tmp_path / "no.json")], "no.json"),
                          (["--schedule", "2,4", "--reason", "x", "--evidence", str(study)], "not a JSON file"),
                          (["--schedule", "5", "--reason", "x"], "uses 5 participants; the study has 6 left")]:
        code, _, err = _run(capsys, "study", "adopt", "--db", str(study), *args)
        assert code == 2 and message in err and "Traceback" not in err, (args, err)
        if "participants" in message:
            assert "error: not adopted (nothing was written to the study)" in err, err
    assert _sha(study) == before
