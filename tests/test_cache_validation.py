"""Every result-cache entry is validated on reading (issue 21, item 6); anything else is a miss, with a warning.

Forged numbers (a class ceiling of 99999, NaN, ±inf, -5e300), wrong types, an entry of something
else, and files that are not regular files (a link to /dev/zero, a FIFO) are refused by the one
reader, :func:`bots_engine.simulation.cache.read_entry`; the summary or ceiling is then recomputed (or,
for a page that only looks, reported as not cached). Real entries, real files; nothing mocked.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import threading
import warnings
from pathlib import Path

import pytest

from bots_engine.config import StudyConfig
from bots_engine.simulation import cache
from bots_engine.simulation.cache import CacheEntryWarning
from bots_engine.study.class_ceiling import CeilingSettings
from bots_engine.study.summary import MeanSE

QUICK = CeilingSettings(mrt_draws=1, search_points=8, search_participants=4, refine_points=2, children=2,
                        refine_steps=1, refine_participants=4, evaluation_participants=16)
REPS = 2


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """A cache folder holding one real summary (the tiny study, 2 repetitions) and one real class ceiling."""
    from conftest import TINY

    folder = tmp_path_factory.mktemp("cache")
    config = StudyConfig.from_dict(TINY)
    summary = cache.cached_summary(config, REPS, folder, workers=1)
    ceiling = cache.cached_class_ceiling(config, QUICK, folder)
    return config, folder, summary, ceiling


@pytest.fixture
def entry(made, tmp_path):
    """A fresh copy of the cache folder: ``(config, folder, summary path, ceiling path, summary, ceiling)``."""
    config, folder, summary, ceiling = made
    copy = tmp_path / "cache"
    shutil.copytree(folder, copy)
    return (config, copy, cache.cache_path(config, REPS, copy), cache.ceiling_path(config, QUICK, copy), summary,
            ceiling)


def _edit(path: Path, change) -> None:
    doc = json.loads(path.read_text())
    change(doc)
    path.write_text(json.dumps(doc))


def _load(config, folder):
    return cache.load_cached_summary(config, REPS, folder)


def test_a_valid_entry_is_read_without_a_warning(entry):
    config, folder, _, _, summary, ceiling = entry
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert _load(config, folder) == summary
        assert cache.cached_class_ceiling(config, QUICK, folder, compute=False) == ceiling


def _metric(name: str, value) -> callable:
    def change(doc):
        doc["summary"][name]["mean"] = value
        doc["summary"][name]["per_rep"] = [value] * REPS
    return change


SUMMARY_FORGERIES = {
    "a return of 99999": (_metric("study_average_return", 99999.0), "outside the plausible range"),
    "a return of -5e300": (_metric("final_round_return", -5e300), "outside the plausible range"),
    "a mean that is not its values' mean": (lambda d: d["summary"]["study_average_return"].update(mean=1.0),
                                            "is not the mean of its per-repetition values"),
    "a disengagement rate of 1.5": (_metric("disengagement_rate", 1.5), "outside the plausible range 0 .. 1"),
    "a text where a number goes": (lambda d: d["summary"]["study_average_return"].update(mean="lots"),
                                   "outside the plausible range"),
    "a negative standard error": (lambda d: d["summary"]["study_average_return"].update(se=-1.0),
                                  "standard error -1.0 is not a number"),
    "the summary a list": (lambda d: d.update(summary=[1, 2]), "its summary is a list"),
    "a field missing": (lambda d: d["summary"].pop("action_mix"), "lacks ['action_mix']"),
    "the wrong number of repetitions": (lambda d: d["summary"]["study_average_return"]["per_rep"].append(1.0),
                                        "not over the 2 repetitions"),
    "action shares that do not add up": (lambda d: d["summary"].update(action_mix=[0.5, 0.5, 0.5, 0.5]),
                                         "action_mix"),
    "another method's result": (lambda d: d["summary"].update(method="ts-fixed"), "its method is 'ts-fixed'"),
    "an entry of another kind": (lambda d: d.update(kind="class-ceiling"), "its kind is 'class-ceiling'"),
    "an entry stored under another key": (lambda d: d.update(key="0" * 64), "its key is '0000"),
    "an entry of another engine": (lambda d: d.update(engine="someone else"), "its engine is 'someone else'"),
    "an entry of another format": (lambda d: d.update(format=3), "its format is '3'"),
    "a per-round list of the wrong length": (lambda d: d["summary"]["per_round_mean_return"].pop(),
                                             "per_round_mean_return"),
    "a boolean for a count": (lambda d: d["summary"].update(participants=True), "its participants is 'True'"),
}


@pytest.mark.parametrize("forgery", list(SUMMARY_FORGERIES))
def test_a_forged_summary_is_a_miss_with_a_warning(entry, forgery):
    config, folder, path, *_ = entry
    change, message = SUMMARY_FORGERIES[forgery]
    _edit(path, change)
    before = path.read_bytes()
    with pytest.warns(CacheEntryWarning, match="ignoring the cache entry") as caught:
        assert _load(config, folder) is None
    assert str(path) in str(caught[0].message) and message in str(caught[0].message), caught[0].message
    assert path.read_bytes() == before  # reading never changes an entry


@pytest.mark.parametrize("text, message", [
    ("NaN", "NaN is not a finite number"), ("Infinity", "Infinity is not a finite number"),
    ("-Infinity", "-Infinity is not a finite number"), ("1e999", "overflows to infinity"),
])
def test_non_finite_numbers_are_not_json_the_cache_reads(entry, text, message):
    config, folder, path, *_ = entry
    doc = json.loads(path.read_text())
    mean = doc["summary"]["study_average_return"]["mean"]
    path.write_text(path.read_text().replace(json.dumps(mean), text, 1))
    assert text in path.read_text()
    with pytest.warns(CacheEntryWarning, match=message):
        assert _load(config, folder) is None


@pytest.mark.parametrize("content, message", [
    (b"", "not strict JSON"), (b"{\"key\": ", "not strict JSON"), (b"\xff\xfe garbage", "not strict JSON"),
    (b"[" * 100_000 + b"]" * 100_000, "not strict JSON"), (b"[1, 2, 3]", "holds a JSON list"),
    (b" " * (cache.MAX_ENTRY_BYTES + 1), "more than an entry's"),
])
def test_damaged_entries_are_a_miss(entry, content, message):
    config, folder, path, *_ = entry
    path.write_bytes(content)
    with pytest.warns(CacheEntryWarning, match=message):
        assert _load(config, folder) is None


def _in_time(fn, seconds: float = 20.0):
    """``fn()`` in a thread: a hang is a failure, not a stuck test run."""
    out: dict = {}
    worker = threading.Thread(target=lambda: out.update(value=fn()), daemon=True)
    worker.start()
    worker.join(seconds)
    assert not worker.is_alive(), "the cache read hung"
    return out.get("value")


@pytest.mark.parametrize("kind", ["a link to /dev/zero", "a link to a valid entry", "a FIFO", "a folder"])
def test_only_regular_files_are_read(entry, tmp_path, kind):
    config, folder, path, *_ = entry
    valid = tmp_path / "valid.json"
    shutil.copyfile(path, valid)
    path.unlink()
    if kind == "a link to /dev/zero":
        path.symlink_to("/dev/zero")
    elif kind == "a link to a valid entry":
        path.symlink_to(valid)
    elif kind == "a FIFO":
        os.mkfifo(path)
    else:
        path.mkdir()
    word = {"a FIFO": r"a FIFO \(named pipe\)", "a folder": "a folder"}.get(kind, "a symbolic link")
    with pytest.warns(CacheEntryWarning, match=f"it is {word}, not a regular file"):
        assert _in_time(lambda: _load(config, folder)) is None


def test_a_refused_entry_is_recomputed_and_replaced_by_a_valid_one(entry):
    config, folder, path, _, summary, _ = entry
    path.write_text(json.dumps({"forged": True}))
    with pytest.warns(CacheEntryWarning, match="ignoring the cache entry"):
        again = cache.cached_summary(config, REPS, folder, workers=1)
    assert again.to_dict() | {"wall_seconds": 0, "seconds_per_study": 0} == summary.to_dict() | {
        "wall_seconds": 0, "seconds_per_study": 0}  # the same numbers, bit for bit
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert _load(config, folder) == again  # the entry was rewritten, valid


def test_a_summary_the_reader_would_refuse_is_never_written(entry, tmp_path):
    config, _, _, _, summary, _ = entry
    bad = dataclasses.replace(summary, study_average_return=MeanSE(float("nan"), 0.0, REPS, (float("nan"),) * REPS))
    folder = tmp_path / "fresh"
    with pytest.warns(CacheEntryWarning, match="not caching the summary"):
        path = cache.store_summary(config, REPS, bad, folder)
    assert not path.exists()


# ----------------------------------------------------------------------------- the class ceiling
def _ceiling(field: str, value) -> callable:
    def change(doc):
        doc["ceiling"][field] = value
        if field == "value":
            doc["ceiling"]["per_draw"] = [value] * QUICK.mrt_draws
    return change


CEILING_FORGERIES = {
    "a class ceiling of 99999": (_ceiling("value", 99999.0), "outside the plausible range"),
    "a class ceiling of -5e300": (_ceiling("value", -5e300), "outside the plausible range"),
    "a text for the ceiling": (_ceiling("value", "high"), "not a number"),
    "a negative standard error": (_ceiling("se", -2.0), "standard error -2.0"),
    "a value that is not its draws' mean": (lambda d: d["ceiling"].update(value=d["ceiling"]["value"] + 50),
                                            "not the mean of its per-draw values"),
    "a parameter outside the space": (lambda d: d["ceiling"]["values"].update(beta_1=1e6), "outside the space"),
    "other search settings": (lambda d: d["ceiling"]["settings"].update(mrt_draws=9), "search settings"),
    "an extra field": (lambda d: d["ceiling"].update(note="x"), "has the fields"),
    "a count that is a text": (_ceiling("evaluations", "many"), "evaluations 'many'"),
    "a bare ceiling (no entry around it)": (lambda d: (d.clear(), d.update(value=1.0)), "its kind is 'None'"),
}


@pytest.mark.parametrize("forgery", list(CEILING_FORGERIES))
def test_a_forged_class_ceiling_is_not_shown(entry, forgery):
    config, folder, _, path, _, _ = entry
    change, message = CEILING_FORGERIES[forgery]
    _edit(path, change)
    with pytest.warns(CacheEntryWarning, match="ignoring the cache entry") as caught:
        assert cache.cached_class_ceiling(config, QUICK, folder, compute=False) is None
    assert message in str(caught[0].message), caught[0].message


@pytest.mark.parametrize("text", ["NaN", "Infinity", "-Infinity"])
def test_a_non_finite_class_ceiling_is_not_shown(entry, text):
    config, folder, _, path, _, _ = entry
    value = json.loads(path.read_text())["ceiling"]["value"]
    path.write_text(path.read_text().replace(json.dumps(value), text))
    with pytest.warns(CacheEntryWarning, match="not a finite number"):
        assert cache.cached_class_ceiling(config, QUICK, folder, compute=False) is None


def test_a_forged_class_ceiling_is_recomputed(entry):
    config, folder, _, path, _, ceiling = entry
    _edit(path, _ceiling("value", 99999.0))
    with pytest.warns(CacheEntryWarning):
        assert cache.cached_class_ceiling(config, QUICK, folder) == ceiling
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert cache.cached_class_ceiling(config, QUICK, folder, compute=False) == ceiling


def test_a_link_to_dev_zero_as_the_class_ceiling_does_not_hang_or_fill_memory(entry):
    config, folder, _, path, _, _ = entry
    path.unlink()
    path.symlink_to("/dev/zero")
    with pytest.warns(CacheEntryWarning, match="symbolic link"):
        assert _in_time(lambda: cache.cached_class_ceiling(config, QUICK, folder, compute=False)) is None
