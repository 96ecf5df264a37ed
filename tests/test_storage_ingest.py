"""Decision-log ingestion (``storage/ingest.py``): one rejection per reason with its line and column, file-level
problems and limits, disengagement, early stopping and gaps.
"""

from __future__ import annotations

import pytest
from storage_testing import HEADER
from storage_testing import edit_row as _edit
from storage_testing import log_csv as _csv
from storage_testing import log_rows as _rows
from storage_testing import record_rows as _record_rows
from storage_testing import store_fingerprint as _fingerprint

from bots_engine import storage
from bots_engine.storage import lifecycle
from bots_engine.storage.ingest import LogSpec, read_table
from bots_engine.storage.store import StoreError, StudyStore

# ----------------------------------------------------------------------------- one rejection per reason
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
    "probability not the MRT's randomisation": (lambda r: _edit(r, 2, "probability", "0.9"), 4, "probability",
                                                "probability 0.9 is not the randomisation of round 0: action 1 is "
                                                "assigned with probability 0.25 (a logged value may differ by at most "
                                                "0.01, for rounding)"),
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


def test_a_rounded_mrt_probability_or_an_empty_one_is_accepted(db):
    rows = _rows(range(4))
    _edit(rows, 2, "probability", "0.251")  # rounding
    _edit(rows, 3, "probability", "")  # not logged
    report = _record_rows(db, rows)
    assert report.ok, report.errors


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


# ----------------------------------------------------------------------------- hostile logs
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


# ----------------------------------------------------------------------------- early stopping, missing participants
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
    before = _fingerprint(db)
    checked = _record_rows(db, rows, allow_missing=True, check_only=True)  # named before anything is recorded
    assert checked.status == "checked" and checked.ok and "nothing was recorded yet" in checked.message
    assert any("participant 1: no rows for day(s) 2-3" in w for w in checked.warnings)
    assert _fingerprint(db) == before
    assert _record_rows(db, rows, check_only=True).status == "rejected"  # the errors recording would give
    report = _record_rows(db, rows, allow_missing=True)
    assert report.status == "recorded" and report.warnings == checked.warnings
    assert any("participant 1: no rows for day(s) 2-3" in w for w in report.warnings)
    assert any("participant(s) 3 have no rows" in w for w in report.warnings)
    with StudyStore.open(db) as store:
        assert store.query("SELECT return_value, days_logged FROM returns WHERE slot = 3") == [(0.0, 0)]
