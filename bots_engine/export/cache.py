"""A disk cache of study summaries, so that comparisons are never recomputed.

A summary (:func:`bots_engine.study.summary.summarise` of ``run_repetitions(config, reps)``) is
stored as JSON under ``cache_dir / "<key>.json"``. The key is a sha256 of

* the config's *simulation* settings (:func:`simulation_settings`): everything that changes a
  simulated result, without the cosmetic fields - the study's name, its start date and the days
  between rounds (calendar only), the budget check and the repetitions field, and the budget-aware
  method's settings for every other method - so two presets that differ only in name share their
  results;
* the number of repetitions;
* the engine's fingerprint (:func:`engine_fingerprint`): the package version and a hash of the
  sources of ``bots_engine`` that compute results, so a changed engine never serves a result it would not compute.

Simulated studies are reproducible bit for bit from these, so a stored summary is exactly what a
rerun would give. Entries of other engine versions stay on disk but are never read.

The folder is ``$BOTS_CACHE_DIR`` when set, else ``~/.cache/bots-study-designer``. Files are
written atomically (temporary file + rename); an unreadable or mismatching file is ignored and
recomputed.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import asdict
from pathlib import Path

from ..config import StudyConfig
from ..methods import get_method
from ..provenance import engine_fingerprint
from ..simulation.parallel import run_repetitions
from ..study.class_ceiling import CeilingSettings, ClassCeiling, class_ceiling
from ..study.summary import StudySummary, summarise

ENV_VAR = "BOTS_CACHE_DIR"
CACHE_FORMAT = 3  # 3: keyed on the simulation settings and the engine fingerprint


def default_cache_dir() -> Path:
    """``$BOTS_CACHE_DIR`` if set, else ``~/.cache/bots-study-designer``."""
    env = os.environ.get(ENV_VAR)
    return Path(env).expanduser() if env else Path.home() / ".cache" / "bots-study-designer"


COSMETIC = {"": ("name", "repetitions"), "schedule": ("start_date", "days_between_rounds", "budget")}


def simulation_settings(config: StudyConfig) -> dict:
    """The config as a dict without the fields that do not change a simulated result (:data:`COSMETIC`)."""
    data = config.to_dict()
    for section, names in COSMETIC.items():
        target = data if not section else data.get(section, {})
        for name in names:
            target.pop(name, None)
    if not get_method(config.optimiser.method).budget_aware:  # only that method reads its section
        data.get("optimiser", {}).pop("budget_aware", None)
    return data


def cache_key(config: StudyConfig, reps: int) -> str:
    """sha256 (hex) of the simulation settings, the number of repetitions and the engine fingerprint."""
    text = json.dumps({"format": CACHE_FORMAT, "config": simulation_settings(config), "reps": int(reps),
                       "engine": engine_fingerprint()}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def cache_path(config: StudyConfig, reps: int, cache_dir: str | Path | None = None) -> Path:
    folder = default_cache_dir() if cache_dir is None else Path(cache_dir)
    return folder / f"{cache_key(config, reps)}.json"


def load_cached_summary(config: StudyConfig, reps: int, cache_dir: str | Path | None = None) -> StudySummary | None:
    """The stored summary for ``(config, reps)``, or None when there is none (or it is unreadable)."""
    path = cache_path(config, reps, cache_dir)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("key") != path.stem or not isinstance(doc.get("summary"), dict):
        return None
    try:
        return StudySummary.from_dict(doc["summary"])
    except (KeyError, TypeError, ValueError):
        return None


def store_summary(config: StudyConfig, reps: int, summary: StudySummary, cache_dir: str | Path | None = None) -> Path:
    """Write ``summary`` for ``(config, reps)`` into the cache (atomically); returns the file."""
    path = cache_path(config, reps, cache_dir)
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {"key": path.stem, "format": CACHE_FORMAT, "reps": int(reps), "engine": engine_fingerprint(),
           "config": config.to_dict(),
           "stored": time.strftime("%Y-%m-%dT%H:%M:%S"), "summary": summary.to_dict()}
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(doc, indent=1), encoding="utf-8")
    os.replace(tmp, path)
    return path


def cached_summary(config: StudyConfig, reps: int, cache_dir: str | Path | None = None, workers: int | None = None,
                   on_done=None) -> StudySummary:
    """``summarise(config, run_repetitions(config, reps))``, read from the cache when stored there before.

    ``workers`` and ``on_done(StudyResult)`` go to :func:`run_repetitions` when it has to run; the
    result does not depend on ``workers``.
    """
    found = load_cached_summary(config, reps, cache_dir)
    if found is not None:
        return found
    t0 = time.perf_counter()
    results = run_repetitions(config, reps, workers=workers, on_done=on_done)
    summary = summarise(config, results, time.perf_counter() - t0)
    store_summary(config, reps, summary, cache_dir)
    return summary


# ----------------------------------------------------------------------------- class ceilings
CEILING_FORMAT = 1


def ceiling_inputs(config: StudyConfig) -> dict:
    """What the class ceiling depends on: the simulation settings without the optimiser, the baselines and the
    BO rounds' sizes (the ceiling is the same for every method and every schedule after the Sobol round)."""
    data = simulation_settings(config)
    data.pop("optimiser", None)
    data.pop("baselines", None)
    data.get("schedule", {}).pop("batch_sizes", None)
    return data


def cached_class_ceiling(config: StudyConfig, settings: CeilingSettings | None = None,
                         cache_dir: str | Path | None = None, compute: bool = True) -> ClassCeiling | None:
    """:func:`~bots_engine.study.class_ceiling.class_ceiling`, stored in the cache folder under its inputs' hash.

    With ``compute=False`` only a stored ceiling is returned (None when there is none), for pages
    that must not spend minutes unasked.
    """
    settings = settings or CeilingSettings()
    text = json.dumps({"format": CEILING_FORMAT, "inputs": ceiling_inputs(config), "search": asdict(settings),
                       "engine": engine_fingerprint()}, sort_keys=True, separators=(",", ":"))
    folder = default_cache_dir() if cache_dir is None else Path(cache_dir)
    path = folder / f"ceiling-{hashlib.sha256(text.encode('utf-8')).hexdigest()}.json"
    try:
        return ClassCeiling.from_dict(json.loads(path.read_text(encoding="utf-8")))
    except (OSError, ValueError, TypeError, KeyError):
        pass
    if not compute:
        return None
    result = class_ceiling(config, settings)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(result.to_dict()), encoding="utf-8")
        os.replace(tmp, path)
    except OSError:
        pass  # a read-only cache folder: the result is still returned
    return result
