"""Decision-log ingestion is bounded before it works and linear while it does (issue 21, item 5).

Columns, file size, line length and the problems listed are capped; reading is one pass that keeps
only the study's columns, packed; duplicate rows are found without a copy per row.
"""

from __future__ import annotations

import hashlib
import time
import tomllib
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from bots_engine import storage
from bots_engine.storage.ingest import (
    COLUMN_ALLOWANCE,
    MAX_ERRORS,
    MAX_FILE_BYTES,
    MAX_LINE_CHARS,
    Cells,
    LogSpec,
    read_table,
    validate,
)

ROOT = Path(__file__).resolve().parent.parent
SPEC = LogSpec(("C", "H", "D"), 10)
KNOWN = ["participant", "day", "C", "H", "D", "action", "probability", "reward", "disengaged"]
SLOTS = range(0, 4)


def _row(p: int, d: int, reward: str = "1234.5") -> list[str]:
    return [str(p), str(d), "0.5", "0.25", "0.125", "1", "0.25", reward, "0"]


def _log(rows: list[list[str]], header: list[str] = KNOWN, end: str = "\n") -> bytes:
    return (end.join(",".join(r) for r in [header, *rows]) + end).encode()


def _valid_rows() -> list[list[str]]:
    return [_row(p, d) for p in SLOTS for d in range(10)]


def _ingest(data: bytes):
    table, errors, warnings = read_table(data, SPEC)
    if table is None:
        return None, errors, warnings
    log, more, w = validate(table, SPEC, SLOTS, allow_missing=True)
    return log, list(errors) + list(more), warnings + w


# ----------------------------------------------------------------------------- the bounds
def test_the_file_size_limit_is_the_dashboards_upload_limit():
    config = tomllib.loads((ROOT / ".streamlit" / "config.toml").read_text())
    assert MAX_FILE_BYTES == config["server"]["maxUploadSize"] * 1024 * 1024  # Streamlit's MB are MiB
    table, errors, _ = read_table(b"x" * (MAX_FILE_BYTES + 1), SPEC)
    assert table is None and f"the limit is {MAX_FILE_BYTES:,}" in errors[0].reason


@pytest.mark.parametrize("columns", [1_000, 32_000, 128_000])
def test_a_header_with_too_many_columns_is_refused_at_once_naming_the_limit(columns):
    header = KNOWN + [f"x{j}" for j in range(columns - len(KNOWN))]
    rows = [_row(p, 0) + ["7"] * (columns - len(KNOWN)) for p in SLOTS]
    data = _log(rows, header)
    t0 = time.perf_counter()
    table, errors, warnings = read_table(data, SPEC)
    seconds = time.perf_counter() - t0
    assert table is None and len(errors) == 1 and not warnings
    limit = len(SPEC.known) + COLUMN_ALLOWANCE
    assert SPEC.max_columns == limit
    assert f"the header has {columns:,} columns" in errors[0].reason and f"at most {limit}" in errors[0].reason
    assert len(errors[0].reason) < 400
    assert seconds < 2.0, seconds  # was 12.6 s at 32k and 173 s at 128k (quadratic in the columns)


def test_a_header_line_too_long_to_parse_is_refused_before_it_is_parsed():
    header = KNOWN + [f"column_{j}" for j in range(500_000)]  # ~7 MB: a 500k-column header
    t0 = time.perf_counter()
    table, errors, _ = read_table(_log([_row(0, 0)], header), SPEC)
    assert table is None and "the header line is" in errors[0].reason and "500,009 columns" in errors[0].reason
    assert time.perf_counter() - t0 < 2.0


def test_a_data_line_too_long_is_refused_with_its_line_number():
    rows = _valid_rows()
    rows[5] = rows[5][:-1] + ["0" + " " * (MAX_LINE_CHARS + 10)]
    table, errors, _ = read_table(_log(rows), SPEC)
    assert table is None and errors[0].reason.startswith("line 7 is ") and f"{MAX_LINE_CHARS:,}" in errors[0].reason


def test_columns_within_the_allowance_are_ignored_with_a_short_warning():
    extra = [f"note_{j}" for j in range(COLUMN_ALLOWANCE)]
    rows = [r + ["x"] * len(extra) for r in _valid_rows()]
    log, errors, warnings = _ingest(_log(rows, KNOWN + extra))
    assert log is not None and not errors and log.num_rows == 40
    assert warnings[0].startswith("ignored column(s) not used by the study: note_0, note_1")
    assert f"and {COLUMN_ALLOWANCE - 20} more" in warnings[0] and len(warnings[0]) < 400


def test_missing_columns_list_a_bounded_number_of_the_found_ones():
    header = [f"col{j}" for j in range(50)]
    table, errors, _ = read_table(_log([["1"] * 50], header), SPEC)
    assert table is None and len(errors) == len(SPEC.required)
    assert all("found columns: col0, col1" in e.reason and "and 30 more" in e.reason for e in errors)
    assert sum(len(e.reason) for e in errors) < 10_000


def test_the_problems_listed_are_the_first_by_line_and_all_are_counted():
    rows = [_row(0, d % 10, "x") for d in range(5_000)]  # every reward bad, and 4,990 duplicates
    log, errors, _ = _ingest(_log(rows))
    assert log is None and len(errors) == MAX_ERRORS
    lines = [e.line for e in errors]
    assert lines == sorted(lines) and lines[0] == 2 and max(lines) <= 2 + MAX_ERRORS  # the first lines, not any
    _, more, _ = validate(read_table(_log(rows), SPEC)[0], SPEC, SLOTS, allow_missing=True)
    assert more.total == 5_000 + 4_990 and len(more) == MAX_ERRORS


def test_a_rejected_log_in_the_store_reports_the_count_and_lists_the_first(tmp_path, tiny_config):
    db = tmp_path / "s.db"
    storage.create_study(tiny_config, db)
    storage.next_round(db, tmp_path / "r")
    before = hashlib.sha256(db.read_bytes()).hexdigest()
    rows = [_row(1, d % 10, "bad") for d in range(3_000)]
    report = storage.record(db, _log(rows), source_name="many.csv", allow_missing=True)
    assert report.status == "rejected" and len(report.errors) == MAX_ERRORS
    assert report.error_count == 3_000 + 2_990 and f"{report.error_count:,} problem(s)" in report.message
    assert f"... and {report.error_count - 50:,} more error(s)" in report.format_errors(50)
    assert hashlib.sha256(db.read_bytes()).hexdigest() == before


# ----------------------------------------------------------------------------- linear time, bounded memory
def _duplicate_log(target_bytes: int) -> bytes:
    rng = np.random.default_rng(0)
    block = "".join(f"{p},{d},{rng.random()!r},{rng.random()!r},{rng.random()!r},{int(rng.integers(4))},0.25,"
                    f"{rng.random() * 9000!r},0\n" for p in SLOTS for d in range(10))
    return (",".join(KNOWN) + "\n" + block * (target_bytes // len(block))).encode()


def test_a_log_of_duplicate_rows_costs_a_small_multiple_of_its_size():
    data = _duplicate_log(8_000_000)
    tracemalloc.start()
    try:
        log, errors, _ = _ingest(data)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert log is None and len(errors) == MAX_ERRORS and errors[0].reason.startswith("duplicate (participant 0, day 0)")
    assert peak < 5 * len(data), (peak, len(data))  # the unbounded version held ~11x (one object per cell)


def test_reading_is_linear_in_the_rows():
    """8x the rows costs about 8x the time; a reader quadratic in the rows would take 64x.

    A complexity check, not a speed target (those are in ``benchmarks/ingest_bounds.py``): the bound
    sits between the two (32x), and each size takes its best of three, so a loaded machine passes.
    """
    small, large = _duplicate_log(2_000_000), _duplicate_log(16_000_000)

    def seconds(data: bytes) -> float:
        best = float("inf")
        for _ in range(3):
            t0 = time.perf_counter()
            _ingest(data)
            best = min(best, time.perf_counter() - t0)
        return best

    ratio = seconds(large) / seconds(small)
    assert ratio < 32, ratio


# ----------------------------------------------------------------------------- the same answers as before
def test_line_endings_and_odd_breaks_read_as_the_csv_module_reads_them():
    rows = _valid_rows()
    for end in ("\n", "\r\n", "\r"):
        log, errors, _ = _ingest(_log(rows, end=end))
        assert log is not None and not errors and log.num_rows == 40 and log.line.max() == 41, end
    odd = [r + ["a\x0bb\u2028c\x1cd"] for r in rows]  # characters str.splitlines breaks at, inside a cell
    log, errors, warnings = _ingest(_log(odd, KNOWN + ["note"]))
    assert log is not None and not errors and log.num_rows == 40 and "note" in warnings[0]


def test_a_quoted_cell_over_two_lines_keeps_the_line_numbers():
    rows = [",".join(r) + ',""' for r in _valid_rows()]
    rows[2] = rows[2][:-2] + '"two\nlines"'
    data = ("\n".join([",".join(KNOWN) + ",note", *rows]) + "\n").encode()
    table, errors, _ = read_table(data, SPEC)
    assert table is not None and not errors and table.num_rows == 40
    assert table.lines[:4].tolist() == [2, 3, 5, 6]  # the third record ends on line 5; the next one is line 6


def test_a_nul_in_a_cell_does_not_shift_the_packed_cells():
    rows = _valid_rows()
    rows[3][7] = "12\x005"
    log, errors, _ = _ingest(_log(rows))
    assert log is None and [(e.line, e.column) for e in errors] == [(5, "reward")]
    assert "not a number" in errors[0].reason
    cells = Cells(["1", "2\x003", "4"])
    assert list(cells) == ["1", "2\ufffd3", "4"] and cells[2] == "4" and len(cells) == 3 and cells[-1] == "4"


def test_cells_is_a_sequence_over_many_chunks():
    values = [str(k) for k in range(20_000)]
    cells = Cells(values)
    assert len(cells) == 20_000 and list(cells) == values
    assert cells[0] == "0" and cells[8191] == "8191" and cells[8192] == "8192" and cells[19_999] == "19999"
    assert cells[5:8] == ["5", "6", "7"]
    with pytest.raises(IndexError):
        cells[20_000]
