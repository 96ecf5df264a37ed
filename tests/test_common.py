"""The engine's small shared things (``bots_engine/common.py``): the atomic write, the timestamp, the presets folder,
the seed streams - and that their users keep their own error types."""

from __future__ import annotations

import errno
import os
import re
import stat
from pathlib import Path

import numpy as np
import pytest

from bots_engine import common
from bots_engine.storage.files import atomic_open as store_atomic_open
from bots_engine.storage.store import StoreError
from bots_engine.sweeps.store import DiskFull, write_atomic


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


def test_atomic_open_replaces_the_file_only_when_the_block_succeeds(tmp_path):
    target = tmp_path / "a.txt"
    with common.atomic_open(target) as fh:
        fh.write("one\r\ntwo\n")
        assert not target.exists() and len(_leftovers(tmp_path)) == 1  # written beside it under a temporary name
    assert target.read_bytes() == b"one\r\ntwo\n"  # UTF-8, newlines as written
    assert stat.S_IMODE(target.stat().st_mode) == 0o644 and _leftovers(tmp_path) == []
    with pytest.raises(RuntimeError, match="half way"):
        with common.atomic_open(target) as fh:
            fh.write("three")
            raise RuntimeError("half way")
    assert target.read_bytes() == b"one\r\ntwo\n" and _leftovers(tmp_path) == []  # the old file kept, nothing left
    path = common.write_atomic(tmp_path / "b.bin", lambda f: f.write(b"\x00\xff"), binary=True, permissions=None)
    assert path.read_bytes() == b"\x00\xff" and stat.S_IMODE(path.stat().st_mode) == 0o600  # mkstemp's own mode


def test_the_error_hook_turns_a_full_disk_into_the_callers_error(tmp_path):
    full = OSError(errno.ENOSPC, "No space left on device")
    seen = []

    def hook(exc):
        seen.append(exc)
        return ValueError(f"mapped: {exc.strerror}") if isinstance(exc, OSError) else None

    def fill(f):
        f.write("x")
        raise full

    with pytest.raises(ValueError, match="mapped: No space left on device") as err:
        common.write_atomic(tmp_path / "c.txt", fill, on_error=hook)
    assert err.value.__cause__ is None and seen == [full] and _leftovers(tmp_path) == []
    with pytest.raises(KeyError):  # an error the hook does not map is raised as it is
        common.write_atomic(tmp_path / "c.txt", lambda f: {}["missing"], on_error=hook)
    with pytest.raises(FileNotFoundError):  # the temporary file cannot even be created: the hook sees that too
        common.write_atomic(tmp_path / "no-folder" / "c.txt", lambda f: None)


def test_the_store_and_the_sweeps_keep_their_own_full_disk_errors(tmp_path, monkeypatch):
    def no_space(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    old = tmp_path / "old.csv"
    old.write_text("kept")
    monkeypatch.setattr(os, "fsync", no_space)
    with pytest.raises(StoreError, match=r"old.csv: the disk is full .*the file was not written \(an older one there is "
                                         r"kept\)"):
        with store_atomic_open(old) as fh:
            fh.write("new")
    with pytest.raises(StoreError, match=r"new.csv: the disk is full .*the file was not written\. Free some space"):
        with store_atomic_open(tmp_path / "new.csv") as fh:
            fh.write("new")
    with pytest.raises(DiskFull) as err:
        write_atomic(tmp_path / "report.html", lambda f: f.write("<html>"))
    assert f"the disk holding {tmp_path} is full: report.html could not be written" in err.value.problems[0]
    assert old.read_text() == "kept" and _leftovers(tmp_path) == [] and not (tmp_path / "new.csv").exists()


def test_utc_now_and_the_presets_folder(tmp_path, monkeypatch):
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", common.utc_now())
    monkeypatch.delenv(common.PRESETS_ENV, raising=False)
    assert common.presets_dir() == Path(__file__).resolve().parent.parent / "presets"
    assert (common.presets_dir() / "default.toml").is_file()
    monkeypatch.setenv(common.PRESETS_ENV, str(tmp_path))
    assert common.presets_dir() == tmp_path
    from bots_engine.sweeps import scenarios

    assert scenarios.presets_dir() == tmp_path  # the sweeps read the same folder


def test_seed_streams_keep_their_values_and_seeds():
    """The values are the history of every stored result: a renumbering would change every number."""
    assert {s.name: int(s) for s in common.SeedStream} == {
        "ASK": 0, "SIMULATION": 1, "AGENT": 2, "INTERVAL": 3, "CEILING": 4, "TOY_TS": 11, "TOY_BOTS": 12, "TOY_Q": 13,
        "TOY_BOTS_EVAL": 14}
    from bots_engine.study.core import round_seed

    for stream in common.SeedStream:
        assert round_seed(7, 2, 5, stream) == int(np.random.SeedSequence([7, 2, 5, int(stream)]).generate_state(1)[0])
