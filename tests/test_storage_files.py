"""Files written for people (``storage/files.py`` and the export bundle, ``storage/bundle.py``): a planted link
never redirects a write, user file names never leave the output folder, an export of a bad store creates
nothing.
"""

from __future__ import annotations

import pytest
from storage_testing import log_csv as _csv
from storage_testing import log_rows as _rows

from bots_engine import storage
from bots_engine.cli import main
from bots_engine.storage.store import StoreError, StudyStore


# ----------------------------------------------------------------------------- planted links, path traversal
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


def test_export_of_a_bad_store_creates_nothing(tmp_path):
    bad = tmp_path / "bad.db"
    bad.write_text("not a database")
    assert main(["study", "export", "--db", str(bad), "--out", str(tmp_path / "out")]) == 2
    assert not (tmp_path / "out").exists()
