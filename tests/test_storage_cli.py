"""``bots study`` (``storage/cli.py``): a whole study from the command line, and its messages.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from storage_testing import edit_row as _edit
from storage_testing import log_csv as _csv
from storage_testing import log_rows as _rows

from bots_engine.cli import main
from bots_engine.config import StudyConfig
from bots_engine.simulation import iterate_study


# ----------------------------------------------------------------------------- bots study
def test_cli_whole_study(tmp_path, tiny_toml, capsys):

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


def test_cli_new_reports_config_and_store_errors(tmp_path, tiny_toml, capsys):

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


def test_cli_record_errors_and_replace(db, tmp_path, capsys):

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
    gaps = tmp_path / "gaps.csv"
    gaps.write_bytes(_csv([r for r in _rows(range(4)) if not (r[0] == "1" and r[1] == "4")]))
    assert main(["study", "record", "--db", str(db), str(gaps), "--check"]) == 0  # checked, not recorded
    out = capsys.readouterr().out
    assert "warning: participant 1: no rows for day(s) 4" in out and "nothing was recorded yet" in out
    assert main(["study", "record", "--db", str(db), str(good), "--check"]) == 0
    assert "are a valid log of round 0" in capsys.readouterr().out
    assert main(["study", "record", "--db", str(db), str(good)]) == 0
    assert main(["study", "record", "--db", str(db), str(good)]) == 0
    assert "nothing changed" in capsys.readouterr().out
    other = tmp_path / "other.csv"
    other.write_bytes(_csv(_rows(range(4), reward="3.0")))
    assert main(["study", "record", "--db", str(db), str(other)]) == 2
    assert "bots study record --replace" in capsys.readouterr().err
    assert main(["study", "record", "--db", str(db), str(other), "--replace", "--reason", "corrected export"]) == 0
    assert "replaced the data of round 0" in capsys.readouterr().out
