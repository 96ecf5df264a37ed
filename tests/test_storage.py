"""The study store, decision-log ingestion and ``bots study``: exact resumption, rejection, atomicity."""

from __future__ import annotations

import hashlib
import json
import sqlite3

import numpy as np
import pandas as pd
import pytest

from bots_engine import storage
from bots_engine.config import StudyConfig
from bots_engine.simulation import iterate_study
from bots_engine.storage import lifecycle
from bots_engine.storage.ingest import LogSpec, read_table, validate
from bots_engine.storage.store import SCHEMA_VERSION, RecordedRound, StoreError, StudyStore, safe_file_name
from bots_engine.study.core import Study
from bots_engine.study.simulated import simulated_rounds

HEADER = ["participant", "day", "C", "H", "D", "action", "probability", "reward"]


# ---------------------------------------------------------------------- helpers
def _rows(slots, days=10, reward="12.5"):
    """Valid decision-log rows: every slot logs ``days`` days (line k + 2 holds rows[k])."""
    return [[str(s), str(d), "1", "0.25", "0.5", "1", "0.25", reward] for s in slots for d in range(days)]


def _csv(rows, header=HEADER) -> bytes:
    return ("\n".join(",".join(r) for r in [header, *rows]) + "\n").encode("utf-8")


def _fingerprint(db) -> tuple[str, str]:
    """Every table's content and the file's bytes."""
    with StudyStore.open(db, readonly=True) as store:
        dump = store.dump()
    return dump, hashlib.sha256(db.read_bytes()).hexdigest()


@pytest.fixture
def db(tmp_path, tiny_config):
    """A tiny study store with round 0 (MRT, slots 0..3, 10 days) proposed."""
    path = tmp_path / "study.db"
    storage.create_study(tiny_config, path)
    storage.next_round(path, tmp_path / "round")
    return path


def _record_rows(db, rows, **kw):
    return storage.record(db, _csv(rows), source_name="log.csv", **kw)


# ---------------------------------------------------------------------- (a) exact agreement with iterate_study
def test_store_study_equals_in_memory_study(tmp_path, tiny_config):
    reference = Study(tiny_config)
    ref = list(simulated_rounds(reference))
    path = tmp_path / "s.db"
    storage.create_study(tiny_config, path)
    for r in ref:
        files = storage.next_round(path, tmp_path / "out")
        assert files.round_index == r.round_index and not files.reused
        assigned = pd.read_csv(files.assignments)
        np.testing.assert_array_equal(assigned["slot"], r.proposal.slots)
        report = storage.simulate_round(path)
        assert report.status == "recorded" and report.round_index == r.round_index
    with StudyStore.open(path) as store:
        for r in ref:
            p = store.proposal(r.round_index)
            assert p.phase == r.phase and p.first_slot == r.proposal.first_slot
            for name in ("unit", "values", "beta", "noise_sd"):
                a, b = getattr(p, name), getattr(r.proposal, name)
                assert (a is None and b is None) or np.array_equal(a, b), (r.round_index, name)
            np.testing.assert_array_equal(p.prior.mean, r.proposal.prior.mean)
            np.testing.assert_array_equal(p.prior.cov, r.proposal.prior.cov)
        returns = dict(store.query("SELECT slot, return_value FROM returns"))
        final_state = store.latest_state()
    expected = np.concatenate([r.returns for r in ref])
    np.testing.assert_array_equal([returns[s] for s in range(expected.size)], expected)  # bit for bit
    assert final_state == json.loads(json.dumps(reference.state_dict()))
    st = storage.status(path)
    assert st["complete"] and st["participants_used"] == 14 and st["rounds_recorded"] == 4
    rec = reference.recommend()
    assert st["best"]["gp_mean"] == pytest.approx(rec.gp_mean)
    iv = st["best"]["interval"]
    assert iv["lower"] < iv["estimate"] < iv["upper"] and iv["new_lower"] < iv["lower"] < iv["upper"] < iv["new_upper"]
    assert iv["points"] == reference.X.shape[0] == 10
    assert iv == reference.recommendation_interval(rec).to_dict()  # the same interval wherever it is computed
    with pytest.raises(StoreError, match="complete"):
        storage.next_round(path, tmp_path / "out")


@pytest.mark.parametrize("overrides", [{"optimiser": {"method": "ts-update"}}, {"policy": {"space": "beta+sigma_a"}},
                                       {"dynamics": {"day_one_hot": True, "observed_features": ["C", "S"]}}],
                         ids=["ts-update", "beta+sigma_a", "day-one-hot"])
def test_store_study_variants_equal_in_memory(tmp_path, tiny_config, overrides):
    cfg = tiny_config.with_overrides(**overrides)
    ref = np.concatenate([r.returns for r in iterate_study(cfg)])
    path = tmp_path / "v.db"
    storage.create_study(cfg, path)
    for _ in range(cfg.schedule.num_rounds):
        files = storage.next_round(path, tmp_path / "out")
        assert storage.simulate_round(path).status == "recorded"
    with StudyStore.open(path) as store:
        returns = [v for (v,) in store.query("SELECT return_value FROM returns ORDER BY slot")]
    np.testing.assert_array_equal(returns, ref)
    prior = json.loads(files.prior.read_text())
    assert len(prior["feature_names"]) == cfg.num_features
    if "policy" in overrides:  # per-participant sigma: in assignments.csv, not one value per arm
        assert all(arm["sigma"] is None for arm in prior["arms"]) and "per participant" in prior["sigma_note"]
        table = pd.read_csv(files.assignments, float_precision="round_trip")
        np.testing.assert_array_equal(table[[f"sigma_{a}" for a in range(4)]].to_numpy(),
                                      table[[f"param_sigma_{a}" for a in range(4)]].to_numpy())


def test_deep_rl_methods_cannot_run_a_real_study(tmp_path, tiny_config):
    from bots_engine.config import ConfigError

    with pytest.raises(ConfigError, match="deep-RL baseline"):
        storage.create_study(tiny_config.with_overrides(optimiser={"method": "dqn"}), tmp_path / "rl.db")
    assert not (tmp_path / "rl.db").exists()


def test_cli_whole_study(tmp_path, tiny_toml, capsys):
    from bots_engine.cli import main

    db, out = tmp_path / "cli.db", tmp_path / "round"
    assert main(["study", "new", str(tiny_toml), "--db", str(db), "--name", "pilot"]) == 0
    assert "created study 'pilot'" in capsys.readouterr().out
    for i in range(4):
        assert main(["study", "next", "--db", str(db), "--out", str(out)]) == 0
        assert f"round {i}" in capsys.readouterr().out
        assert main(["study", "simulate-round", "--db", str(db)]) == 0
        assert f"recorded round {i}" in capsys.readouterr().out
    assert main(["study", "status", "--db", str(db)]) == 0
    text = capsys.readouterr().out
    assert "participants used 14 of 14" in text and "best parameters so far" in text and "complete" in text
    assert main(["study", "export", "--db", str(db), "--out", str(tmp_path / "export")]) == 0
    ref = np.concatenate([r.returns for r in iterate_study(StudyConfig.from_toml(tiny_toml))])
    returns = pd.read_csv(tmp_path / "export" / "returns.csv", float_precision="round_trip")
    np.testing.assert_array_equal(returns["return"], ref)
    assert main(["study", "next", "--db", str(db), "--out", str(out)]) == 2
    assert "the study is complete" in capsys.readouterr().err


def test_next_is_idempotent_and_files_describe_the_round(tmp_path, db):
    before = _fingerprint(db)
    files = storage.next_round(db, tmp_path / "again")
    assert files.reused and files.round_index == 0
    assert _fingerprint(db) == before  # nothing recomputed or rewritten in the store
    prior = json.loads(files.prior.read_text())
    assert prior["round"] == 0 and prior["policy"] == "mrt" and prior["feature_names"] == ["intercept", "C", "H", "D"]
    assert prior["randomisation_probabilities"] == [0.25] * 4 and len(prior["arms"]) == 4
    assert np.array(prior["arms"][2]["cov"]).shape == (4, 4) and prior["arms"][0]["sigma"] == 25.0
    table = pd.read_csv(files.assignments)
    assert list(table["slot"]) == [0, 1, 2, 3] and (table["p_action_1"] == 0.25).all()
    assert (table["prior_id"] == prior["prior_id"]).all()
    storage.export(db, tmp_path / "early")  # an export before any data: the proposal, no observations
    rounds = pd.read_csv(tmp_path / "early" / "rounds.csv")
    assert list(rounds["status"]) == ["proposed"] and pd.read_csv(tmp_path / "early" / "observations.csv").empty
    assert json.loads((tmp_path / "early" / "bundle" / "proposals" / "round_0.json").read_text())["phase"] == "mrt"


# ---------------------------------------------------------------------- (b) one rejection per reason
def _edit(rows, k, col, value):
    rows[k][HEADER.index(col)] = value
    return rows


BAD_INPUTS = {
    "unknown participant": (lambda r: _edit(r, 1, "participant", "99"), 3, "participant",
                            "unknown participant 99: not a slot of round 0 (slots 0..3)"),
    "participant not an integer": (lambda r: _edit(r, 1, "participant", "1.5"), 3, "participant", "must be an integer"),
    "day out of range": (lambda r: _edit(r, 4, "day", "10"), 6, "day", "day 10 out of range 0..9"),
    "negative day": (lambda r: _edit(r, 4, "day", "-1"), 6, "day", "day -1 out of range 0..9"),
    "day not an integer": (lambda r: _edit(r, 4, "day", "2.5"), 6, "day", "day must be an integer (got '2.5')"),
    "duplicate participant-day": (lambda r: r + [list(r[3])], 42, "day",
                                  "duplicate (participant 0, day 3): also on line 5"),
    "action out of range": (lambda r: _edit(r, 7, "action", "4"), 9, "action", "action 4 out of range 0..3"),
    "missing feature": (lambda r: _edit(r, 8, "H", ""), 10, "H", "missing value"),
    "non-numeric feature": (lambda r: _edit(r, 8, "D", "high"), 10, "D", "not a number (got 'high')"),
    "NaN reward": (lambda r: _edit(r, 9, "reward", "nan"), 11, "reward", "NaN/inf is not allowed (got 'nan')"),
    "inf reward": (lambda r: _edit(r, 9, "reward", "-inf"), 11, "reward", "NaN/inf is not allowed"),
    "overflowing reward": (lambda r: _edit(r, 9, "reward", "1e999"), 11, "reward", "not a finite number"),
    "non-numeric reward": (lambda r: _edit(r, 9, "reward", "12_5"), 11, "reward", "not a number (got '12_5')"),
    # finite, but the sums and regressions of such numbers overflow
    "huge reward": (lambda r: _edit(r, 9, "reward", "1e308"), 11, "reward", "the magnitude must be at most 1e+09"),
    "huge feature": (lambda r: _edit(r, 8, "H", "-2e9"), 10, "H", "the magnitude must be at most 1e+09"),
    "missing reward": (lambda r: _edit(r, 9, "reward", " "), 11, "reward", "missing value"),
    "probability outside [0, 1]": (lambda r: _edit(r, 2, "probability", "1.5"), 4, "probability",
                                   "probability 1.5 outside [0, 1]"),
    "wrong number of fields": (lambda r: _edit(r, 5, "reward", "1,2"), 7, None, "expected 8 fields, found 9"),
    "participant without rows": (lambda r: [x for x in r if x[0] != "2"], None, "participant",
                                 "no rows for participant(s) 2 of round 0"),
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_each_bad_input_is_rejected_and_leaves_the_store_unchanged(db, case):
    mutate, line, column, reason = BAD_INPUTS[case]
    before = _fingerprint(db)
    report = _record_rows(db, mutate(_rows(range(4))))
    assert report.status == "rejected" and not report.ok
    assert [(e.line, e.column) for e in report.errors] == [(line, column)], report.errors
    assert reason in report.errors[0].reason
    assert _fingerprint(db) == before


def test_missing_column_and_file_level_problems(db):
    before = _fingerprint(db)
    no_reward = [r[:-1] for r in _rows(range(4))]
    report = storage.record(db, _csv(no_reward, HEADER[:-1]), source_name="x.csv")
    assert report.status == "rejected"
    assert report.errors[0][:2] == (1, "reward") and "missing required column 'reward'" in report.errors[0].reason
    for data, reason in [(b"", "empty"), (b"\xff\xfe\x00garbage", "not UTF-8"),
                         (b"participant;day;C;H;D;action;reward\n0;0;1;0;0;1;5\n", "semicolon-separated"),
                         (",".join(HEADER).encode() + b"\n", "no data rows")]:
        report = storage.record(db, data, source_name="x.csv")
        assert report.status == "rejected" and reason in report.errors[0].reason, (data, report.errors)
    assert _fingerprint(db) == before


def test_every_bad_row_is_reported_with_its_line(db):
    rows = _rows(range(4))
    _edit(rows, 0, "action", "7")
    _edit(rows, 10, "reward", "inf")
    _edit(rows, 10, "C", "x")
    _edit(rows, 39, "participant", "12")
    report = _record_rows(db, rows)
    assert [(e.line, e.column) for e in report.errors] == [(2, "action"), (12, "C"), (12, "reward"),
                                                           (41, "participant")]
    table = report.format_errors(limit=2)
    assert "line" in table.splitlines()[0] and "... and 2 more error(s)" in table


def test_disengagement_rules(db):
    before = _fingerprint(db)
    header = HEADER + ["disengaged"]
    rows = [r + ["0"] for r in _rows(range(4))]
    rows[3][-1] = "1"  # participant 0 leaves on day 3 but logs days 4.. too
    report = storage.record(db, _csv(rows, header), source_name="x.csv")
    assert report.status == "rejected"
    assert report.errors[0][:2] == (6, "day") and "disengaged on day 3 (line 5)" in report.errors[0].reason
    assert len(report.errors) == 6  # days 4..9 of participant 0
    rows = [r + ["2"] for r in _rows(range(4))]
    report = storage.record(db, _csv(rows, header), source_name="y.csv")
    assert report.errors[0].column == "disengaged" and "must be 0 or 1" in report.errors[0].reason
    assert _fingerprint(db) == before


def test_row_and_size_limits(db, monkeypatch):
    spec = LogSpec(("C", "H", "D"), 10, max_rows=5)
    table, errors, _ = read_table(_csv(_rows(range(4))), spec)
    assert table is None and "more than 5 data rows" in errors[0].reason
    table, errors, _ = read_table(_csv(_rows(range(4))), LogSpec(("C", "H", "D"), 10, max_bytes=100))
    assert table is None and "limit is 100" in errors[0].reason
    log = db.parent / "big.csv"
    log.write_bytes(_csv(_rows(range(4))))
    monkeypatch.setattr(lifecycle, "MAX_FILE_BYTES", 100)
    with pytest.raises(StoreError, match="limit for a decision log is 100"):
        storage.record(db, log)


def test_log_for_a_round_not_yet_proposed_is_refused(tmp_path, tiny_config):
    path = tmp_path / "fresh.db"
    storage.create_study(tiny_config, path)
    report = storage.record(path, _csv(_rows(range(4))), source_name="x.csv")
    assert report.status == "rejected" and "no round is awaiting data" in report.message


# ---------------------------------------------------------------------- (c) atomic writes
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


def test_unusable_numbers_found_by_the_study_are_a_rejection_not_a_crash(db, monkeypatch):
    def refuse(self, outcome, proposal=None):
        raise ValueError("returns must be finite numbers")

    monkeypatch.setattr(Study, "tell", refuse)
    before = _fingerprint(db)
    report = _record_rows(db, _rows(range(4)))
    assert report.status == "rejected" and "returns must be finite numbers" in report.message
    assert _fingerprint(db) == before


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


def test_cli_new_reports_config_and_store_errors(tmp_path, tiny_toml, capsys):
    from bots_engine.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text("[schedule]\nmrt_size = 0\n", encoding="utf-8")
    assert main(["study", "new", str(bad), "--db", str(tmp_path / "a.db")]) == 2
    assert "invalid configuration" in capsys.readouterr().err and not (tmp_path / "a.db").exists()
    assert main(["study", "new", str(tiny_toml), "--db", str(tmp_path / "a.db")]) == 0
    assert main(["study", "new", str(tiny_toml), "--db", str(tmp_path / "a.db")]) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(["study", "simulate-round", "--db", str(tmp_path / "a.db")]) == 2
    assert "no round is awaiting data" in capsys.readouterr().err
    assert main(["study", "record", "--db", str(tmp_path / "a.db"), str(tmp_path / "nope.csv")]) == 2
    assert "no such decision-log file" in capsys.readouterr().err


# ---------------------------------------------------------------------- (d) re-recording and replace
def test_rerecording_is_idempotent_and_replace_rules(db, tmp_path):
    first = _csv(_rows(range(4)))
    assert storage.record(db, first, source_name="a.csv").status == "recorded"
    before = _fingerprint(db)
    again = storage.record(db, first, source_name="a-copy.csv")
    assert again.status == "unchanged" and "already recorded as round 0" in again.message
    assert again.rows == 40 and again.participants == 4
    assert _fingerprint(db) == before

    second = _csv(_rows(range(4), reward="20.0"))
    refused = storage.record(db, second, source_name="b.csv")
    assert refused.status == "rejected" and _fingerprint(db) == before
    assert "round 0 is already recorded from 'a.csv'" in refused.message and "--replace" in refused.message

    storage.next_round(db, tmp_path / "r1")  # round 1 proposed from the first data: kept as issued
    with StudyStore.open(db) as store:
        issued = store.proposal_json(1)
    replaced = storage.record(db, second, source_name="b.csv", replace=True)
    assert replaced.status == "replaced" and "kept as issued" in replaced.message
    with StudyStore.open(db) as store:
        assert store.proposal_json(1) == issued
        assert [r for (r,) in store.query("SELECT return_value FROM returns ORDER BY slot")] == [200.0] * 4
        state = store.latest_state()
        assert [s.active for s in store.sources()] == [False, True]  # the first file is kept, inactive
    fresh = Study(StudyStore.open(db).study().config)
    fresh.tell(validate(read_table(second, LogSpec(("C", "H", "D"), 10))[0], LogSpec(("C", "H", "D"), 10),
                        range(4))[0].outcome(range(4), 10))
    assert state == json.loads(json.dumps(fresh.state_dict()))  # replayed from the state before round 0

    storage.simulate_round(db)  # round 1 recorded: round 0 is no longer the last recorded round
    late = storage.record(db, first, source_name="a.csv", replace=True)
    assert late.status == "rejected" and "only the last recorded round (round 1)" in late.message


def test_cli_record_errors_and_replace(db, tmp_path, capsys):
    from bots_engine.cli import main

    good, bad = tmp_path / "good.csv", tmp_path / "bad.csv"
    good.write_bytes(_csv(_rows(range(4))))
    rows = _rows(range(4))
    for k in range(40):
        _edit(rows, k, "reward", "oops")
    for k in range(20):
        _edit(rows, k, "action", "9")
    bad.write_bytes(_csv(rows))
    assert main(["study", "record", "--db", str(db), str(bad)]) == 2
    err = capsys.readouterr().err
    assert "60 problem(s); nothing was recorded" in err and "... and 10 more error(s)" in err
    assert err.count("not a number (got 'oops')") + err.count("action 9 out of range 0..3") == 50
    assert main(["study", "record", "--db", str(db), str(good)]) == 0
    assert main(["study", "record", "--db", str(db), str(good)]) == 0
    assert "nothing changed" in capsys.readouterr().out
    other = tmp_path / "other.csv"
    other.write_bytes(_csv(_rows(range(4), reward="3.0")))
    assert main(["study", "record", "--db", str(db), str(other)]) == 2
    assert "use --replace" in capsys.readouterr().err
    assert main(["study", "record", "--db", str(db), str(other), "--replace"]) == 0
    assert "replaced the data of round 0" in capsys.readouterr().out


# ---------------------------------------------------------------------- (e) not a store, newer schema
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


# ---------------------------------------------------------------------- (f) path traversal
@pytest.mark.parametrize("name, safe", [("../../etc/passwd", "passwd"), ("..\\..\\win.ini", "win.ini"),
                                        ("/abs/log.csv", "log.csv"), ("..", "log.csv"), (".hidden.csv", "hidden.csv"),
                                        ("round 1 (final).csv", "round_1__final_.csv"), ("", "log.csv"),
                                        ("a/b/../../../c.csv", "c.csv"), ("ünï.csv", "_n_.csv")])
def test_safe_file_name(name, safe):
    assert safe_file_name(name) == safe


def test_user_file_names_never_escape_the_output_folder(db, tmp_path):
    report = storage.record(db, _csv(_rows(range(4))), source_name="../../../evil.csv")
    assert report.status == "recorded" and report.source_name == "evil.csv"
    with StudyStore.open(db) as store:  # a tampered store: the stored name itself climbs out
        store.conn.execute("UPDATE sources SET file_name = '../../../../tampered.csv'")
    out = tmp_path / "deep" / "export"
    paths = storage.export(db, out)
    assert all(p.resolve().is_relative_to(out.resolve()) for p in paths)
    assert not list(tmp_path.rglob("evil.csv")) and not list(tmp_path.rglob("tampered.csv"))
    logs = sorted(p.name for p in (out / "logs").iterdir() if p.is_file())
    assert logs == ["round_0_source_1_tampered.csv"]


# ---------------------------------------------------------------------- (g) early stopping, missing participants
def test_early_stopping_participants_are_valid(db):
    header = HEADER + ["disengaged"]
    rows = []
    for slot, days in [(0, 10), (1, 4), (2, 1), (3, 7)]:
        for d in range(days):
            rows.append([str(slot), str(d), "0", "0.5", "0.5", str(d % 4), "", f"{slot + d}.5",
                         "1" if (slot == 1 and d == 3) else ""])
    rows.reverse()  # any row order
    report = storage.record(db, _csv(rows, header), source_name="early.csv")
    assert report.status == "recorded" and report.rows == 22 and report.participants == 4
    with StudyStore.open(db) as store:
        returns = store.query("SELECT slot, return_value, days_logged, disengaged FROM returns ORDER BY slot")
        state = store.latest_state()
        probs = store.query("SELECT COUNT(*) FROM observations WHERE probability IS NULL")
    expected = [(0, sum(d + 0.5 for d in range(10)), 10, 0), (1, sum(1 + d + 0.5 for d in range(4)), 4, 1),
                (2, 2.5, 1, 0), (3, sum(3 + d + 0.5 for d in range(7)), 7, 0)]
    assert returns == expected
    assert len(state["data_rewards"]) == 21  # the disengagement day counts toward the return, not learning
    assert state["data_rewards"][10:14] == [1.5, 2.5, 3.5, 2.5] and probs == [(22,)]
    assert all(f[0] == 1.0 for f in state["data_features"])


def test_gaps_warn_and_missing_participants_need_the_flag(db):
    rows = [r for r in _rows(range(4)) if not (r[0] == "1" and r[1] in ("2", "3"))]
    rows = [r for r in rows if r[0] != "3"]
    report = _record_rows(db, rows)
    assert report.status == "rejected" and report.errors[0].reason.startswith("no rows for participant(s) 3")
    report = _record_rows(db, rows, allow_missing=True)
    assert report.status == "recorded"
    assert any("participant 1: no rows for day(s) 2-3" in w for w in report.warnings)
    assert any("participant(s) 3 have no rows" in w for w in report.warnings)
    with StudyStore.open(db) as store:
        assert store.query("SELECT return_value, days_logged FROM returns WHERE slot = 3") == [(0.0, 0)]
