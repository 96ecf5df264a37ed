"""A disk cache of study summaries and class ceilings, so that comparisons are never recomputed.

A summary (:func:`bots_engine.study.summary.summarise` of ``run_repetitions(config, reps)``) is
stored as JSON under ``cache_dir / "<key>.json"``. The key is a sha256 of

* the config's *simulation* settings (:func:`bots_engine.config.simulation_settings`): everything that changes a
  simulated result, without the cosmetic fields - the study's name, its start date and the days
  between rounds (calendar only), the budget check and the repetitions field, and the budget-aware
  method's settings for every other method - so two presets that differ only in name share their
  results;
* the number of repetitions;
* the engine's fingerprint (:func:`engine_fingerprint`): the package version and a hash of the
  sources of ``bots_engine`` that compute results, so a changed engine never serves a result it would not compute.

Simulated studies are reproducible bit for bit from these, so a stored summary is exactly what a
rerun would give. Entries of other engine versions stay on disk but are never read. A class
ceiling is stored the same way under ``ceiling-<key>.json`` (:func:`cached_class_ceiling`).

**Every entry is validated on reading** (:func:`read_entry`, the one reader of both kinds): only a
regular file is opened (``os.lstat`` + ``S_ISREG`` first, then ``O_NOFOLLOW | O_NONBLOCK`` and
the same check on the open file - never a symbolic link, a FIFO or a device such as ``/dev/zero``),
at most :data:`MAX_ENTRY_BYTES`; it must be strict JSON (no ``NaN``/``Infinity``, no number that
overflows to infinity) of this format and kind, carrying the key it is stored under - the hash of
what it was computed from - and its contents must have the types, shapes and plausible ranges of a
result of that config (:func:`summary_problems`, :func:`ceiling_problems`: returns within what the
dynamics can give over an episode, a rate in [0, 1], a standard error >= 0, the mean of its
per-repetition values, ...). Anything else is a **miss**: the result is recomputed (or, for a page
that only looks, treated as not cached) and a :class:`CacheEntryWarning` (a :func:`warnings.warn`
``UserWarning``; the app can record and show it) names the file and what was wrong. Writing
checks the same rules first - an entry that would be refused is not written - and goes through a
fresh exclusive temporary file renamed into place
(:func:`bots_engine.common.write_atomic`). The folder is ``$BOTS_CACHE_DIR`` when set,
else ``~/.cache/bots-study-designer``; a folder that cannot be written only costs the caching.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import stat
import time
import warnings
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

from ..common import write_atomic
from ..config import COSMETIC, StudyConfig, simulation_settings  # noqa: F401 - the cache's key reads them
from ..optimisation.space import make_space
from ..provenance import engine_fingerprint
from ..study.class_ceiling import CeilingSettings, ClassCeiling, class_ceiling
from ..study.summary import MeanSE, StudySummary, summarise
from .parallel import run_repetitions

ENV_VAR = "BOTS_CACHE_DIR"
CACHE_FORMAT = 4  # 3: keyed on the simulation settings and the engine fingerprint; 4: entries validated on reading
MAX_ENTRY_BYTES = 4 * 1024 * 1024  # a summary is a few kB (its per-repetition values); a ceiling less
SUMMARY_KIND, CEILING_KIND = "study-summary", "class-ceiling"


_METRICS = tuple(f.name for f in fields(StudySummary) if f.type in ("MeanSE", MeanSE))  # mean ± SE metrics


class CacheEntryWarning(UserWarning):
    """A cache entry was not used (it was not a valid entry for what was asked); the result is recomputed."""


def default_cache_dir() -> Path:
    """``$BOTS_CACHE_DIR`` if set, else ``~/.cache/bots-study-designer``."""
    env = os.environ.get(ENV_VAR)
    return Path(env).expanduser() if env else Path.home() / ".cache" / "bots-study-designer"


def cache_key(config: StudyConfig, reps: int) -> str:
    """sha256 (hex) of the simulation settings, the number of repetitions and the engine fingerprint."""
    text = json.dumps({"format": CACHE_FORMAT, "config": simulation_settings(config), "reps": int(reps),
                       "engine": engine_fingerprint()}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def cache_path(config: StudyConfig, reps: int, cache_dir: str | Path | None = None) -> Path:
    folder = default_cache_dir() if cache_dir is None else Path(cache_dir)
    return folder / f"{cache_key(config, reps)}.json"


def load_cached_summary(config: StudyConfig, reps: int, cache_dir: str | Path | None = None) -> StudySummary | None:
    """The stored summary for ``(config, reps)``, or None when there is none - or it is not a valid one (then with a
    :class:`CacheEntryWarning`; see the module docstring)."""
    path = cache_path(config, reps, cache_dir)
    doc = read_entry(path, SUMMARY_KIND, path.stem)
    if doc is None:
        return None
    problems = summary_problems(doc.get("summary"), config, reps)
    if doc.get("reps") != reps:
        problems.insert(0, f"it is for {doc.get('reps')!r} repetitions, not {reps}")
    if not problems:
        try:
            return StudySummary.from_dict(doc["summary"])
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            problems = [f"its summary does not load ({type(exc).__name__}: {str(exc)[:120]})"]
    _refused(path, problems[0])
    return None


def store_summary(config: StudyConfig, reps: int, summary: StudySummary, cache_dir: str | Path | None = None) -> Path:
    """Write ``summary`` for ``(config, reps)`` into the cache (atomically); returns the file.

    A summary the reader would refuse (e.g. a non-finite number) is not written: the warning says
    why, and the path is returned all the same (it holds no entry). An ``OSError`` of the write is raised.
    """
    path = cache_path(config, reps, cache_dir)
    data = summary.to_dict()
    problems = summary_problems(json.loads(json.dumps(data)), config, reps)
    if problems:
        warnings.warn(CacheEntryWarning(f"not caching the summary for {path.name}: {problems[0]}"), stacklevel=2)
        return path
    doc = {"key": path.stem, "kind": SUMMARY_KIND, "format": CACHE_FORMAT, "reps": int(reps),
           "engine": engine_fingerprint(), "config": config.to_dict(), "stored": time.strftime("%Y-%m-%dT%H:%M:%S"),
           "summary": data}
    _write_entry(path, doc)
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
    try:
        store_summary(config, reps, summary, cache_dir)
    except OSError as exc:  # a read-only or full cache folder: the result is still returned
        warnings.warn(CacheEntryWarning(f"could not write the cache entry in {cache_dir or default_cache_dir()}: "
                                        f"{exc.strerror or exc}"), stacklevel=2)
    return summary


# ----------------------------------------------------------------------------- class ceilings
CEILING_FORMAT = 2  # 2: the entry carries its key and kind and is validated on reading


def ceiling_inputs(config: StudyConfig) -> dict:
    """What the class ceiling depends on: the simulation settings without the optimiser, the baselines and the
    BO rounds' sizes (the ceiling is the same for every method and every schedule after the Sobol round)."""
    data = simulation_settings(config)
    data.pop("optimiser", None)
    data.pop("baselines", None)
    data.get("schedule", {}).pop("batch_sizes", None)
    return data


def ceiling_path(config: StudyConfig, settings: CeilingSettings | None = None,
                 cache_dir: str | Path | None = None) -> Path:
    """``ceiling-<sha256 of the ceiling's inputs, the search settings and the engine fingerprint>.json``."""
    settings = settings or CeilingSettings()
    text = json.dumps({"format": CEILING_FORMAT, "inputs": ceiling_inputs(config), "search": asdict(settings),
                       "engine": engine_fingerprint()}, sort_keys=True, separators=(",", ":"))
    folder = default_cache_dir() if cache_dir is None else Path(cache_dir)
    return folder / f"ceiling-{hashlib.sha256(text.encode('utf-8')).hexdigest()}.json"


def load_cached_class_ceiling(config: StudyConfig, settings: CeilingSettings | None = None,
                              cache_dir: str | Path | None = None) -> ClassCeiling | None:
    """The stored class ceiling, or None when there is none - or it is not a valid one (then with a warning)."""
    settings = settings or CeilingSettings()
    path = ceiling_path(config, settings, cache_dir)
    doc = read_entry(path, CEILING_KIND, path.stem)
    if doc is None:
        return None
    problems = ceiling_problems(doc.get("ceiling"), config, settings)
    if not problems:
        try:
            return ClassCeiling.from_dict(doc["ceiling"])
        except (KeyError, TypeError, ValueError) as exc:
            problems = [f"its class ceiling does not load ({type(exc).__name__}: {str(exc)[:120]})"]
    _refused(path, problems[0])
    return None


def cached_class_ceiling(config: StudyConfig, settings: CeilingSettings | None = None,
                         cache_dir: str | Path | None = None, compute: bool = True,
                         on_step=None) -> ClassCeiling | None:
    """:func:`~bots_engine.study.class_ceiling.class_ceiling`, stored in the cache folder under its inputs' hash.

    With ``compute=False`` only a stored ceiling is returned (None when there is none, or when the
    stored one is refused), for pages that must not spend minutes unasked. ``on_step(done, total)``:
    the search's progress (see :func:`~bots_engine.study.class_ceiling.class_ceiling`).
    """
    settings = settings or CeilingSettings()
    found = load_cached_class_ceiling(config, settings, cache_dir)
    if found is not None or not compute:
        return found
    result = class_ceiling(config, settings, on_step=on_step)
    path = ceiling_path(config, settings, cache_dir)
    data = json.loads(json.dumps(result.to_dict()))
    problems = ceiling_problems(data, config, settings)
    if problems:
        warnings.warn(CacheEntryWarning(f"not caching the class ceiling {path.name}: {problems[0]}"), stacklevel=2)
        return result
    try:
        _write_entry(path, {"key": path.stem, "kind": CEILING_KIND, "format": CEILING_FORMAT,
                            "engine": engine_fingerprint(), "ceiling": data})
    except OSError:
        pass  # a read-only cache folder: the result is still returned
    return result


# ----------------------------------------------------------------------------- reading and writing entries
def _refused(path: Path, why: str, what: str = "recomputing it") -> None:
    warnings.warn(CacheEntryWarning(f"ignoring the cache entry {path}: {why}; {what}"), stacklevel=3)


def _mode_name(mode: int) -> str:
    for test, name in ((stat.S_ISLNK, "a symbolic link"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket"), (stat.S_ISDIR, "a folder")):
        if test(mode):
            return name
    return "not a regular file"


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a finite number")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"{text[:40]} overflows to infinity")
    return value


def read_entry(path: str | Path, kind: str, key: str) -> dict | None:
    """The JSON document of the cache entry at ``path`` if it is a valid entry of ``kind`` stored under ``key``.

    None when there is no file (silently) or when it is refused (with a :class:`CacheEntryWarning`):
    not a regular file (symbolic link, FIFO, device, folder), larger than :data:`MAX_ENTRY_BYTES`,
    not strict JSON (``NaN``, ``Infinity``, a number overflowing to infinity, nesting too deep), not
    an object, or of another kind, format, key or engine. The contents are the caller's to check.
    """
    path = Path(path)
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return None
    except OSError as exc:
        _refused(path, f"it cannot be examined ({exc.strerror or exc})")
        return None
    if not stat.S_ISREG(st.st_mode):
        _refused(path, f"it is {_mode_name(st.st_mode)}, not a regular file")
        return None
    if st.st_size > MAX_ENTRY_BYTES:
        _refused(path, f"it is {st.st_size:,} bytes, more than an entry's {MAX_ENTRY_BYTES:,}")
        return None
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0))
    except OSError as exc:
        _refused(path, f"it cannot be opened ({exc.strerror or exc})")
        return None
    with os.fdopen(fd, "rb") as fh:
        now = os.fstat(fh.fileno())
        if not stat.S_ISREG(now.st_mode) or (now.st_dev, now.st_ino) != (st.st_dev, st.st_ino):
            _refused(path, "it was replaced while it was being opened")
            return None
        raw = fh.read(MAX_ENTRY_BYTES + 1)
    if len(raw) > MAX_ENTRY_BYTES:
        _refused(path, f"it is more than an entry's {MAX_ENTRY_BYTES:,} bytes")
        return None
    try:
        doc = json.loads(raw.decode("utf-8"), parse_constant=_no_constant, parse_float=_finite_float)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        _refused(path, f"it is not strict JSON ({type(exc).__name__}: {str(exc)[:120]})")
        return None
    if not isinstance(doc, dict):
        _refused(path, f"it holds a JSON {type(doc).__name__}, not an entry")
        return None
    fmt = CACHE_FORMAT if kind == SUMMARY_KIND else CEILING_FORMAT
    for name, want in (("kind", kind), ("format", fmt), ("key", key), ("engine", engine_fingerprint())):
        if doc.get(name) != want:
            found = doc.get(name)
            _refused(path, f"its {name} is {str(found)[:70]!r}, not {str(want)[:70]!r} (an entry for something else, "
                           "or edited)")
            return None
    return doc


def _write_entry(path: Path, doc: dict) -> None:
    """Strict JSON into a fresh exclusive temporary file beside ``path``, renamed over it when complete."""
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(doc, indent=1, allow_nan=False)
    write_atomic(path, lambda fh: fh.write(text), permissions=None)  # the cache is the user's own: kept 0600


# ----------------------------------------------------------------------------- what a valid entry holds
def return_bounds(config: StudyConfig) -> tuple[float, float]:
    """Generous bounds of a participant's return under ``config``'s dynamics: ``±L (max |mu| + max |rho| + 6 sd)``.

    A day's step count is ``mu[c] + (1 - h) rho_a`` (``0 <= h <= 1``), plus Gamma noise of standard
    deviation ``step_noise_sd`` in the stochastic variant; a return sums ``L = episode_length`` days.
    """
    d = config.dynamics
    daily = (max(abs(float(m)) for m in d.baseline_steps)
             + max(abs(float(d.generic_reward)), abs(float(d.tailored_reward)), abs(float(d.wrong_tailored_reward)))
             + 6.0 * abs(float(getattr(d, "step_noise_sd", 0.0) or 0.0)))
    hi = config.schedule.episode_length * daily * (1 + 1e-9) + 1e-9
    return -hi, hi


def _number(value: Any, lo: float, hi: float) -> bool:
    return (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            and lo <= value <= hi)


def _integer(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _close(a: float, b: float, scale: float) -> bool:
    return abs(a - b) <= 1e-9 * max(abs(a), abs(b), scale, 1.0)


def _mean_se_problem(name: str, data: Any, reps: int, lo: float, hi: float) -> str | None:
    if not isinstance(data, dict):
        return f"{name} is a {type(data).__name__}, not a mean with its standard error"
    values = data.get("per_rep")
    if not _integer(data.get("n")) or data["n"] != reps or not isinstance(values, list) or len(values) != reps:
        return f"{name} is not over the {reps} repetitions asked for"
    if not all(_number(v, lo, hi) for v in values) or not _number(data.get("mean"), lo, hi):
        return f"{name} holds values outside the plausible range {lo:.6g} .. {hi:.6g} (or not numbers)"
    if not _number(data.get("se"), 0.0, hi - lo):
        return f"{name}'s standard error {data.get('se')!r} is not a number in 0 .. {hi - lo:.6g}"
    if not _close(float(data["mean"]), math.fsum(values) / reps, hi):
        return f"{name}'s mean {data['mean']!r} is not the mean of its per-repetition values"
    ci = data.get("ci95")
    if ci is not None and not (isinstance(ci, list) and len(ci) == 2 and all(isinstance(v, (int, float)) for v in ci)):
        return f"{name}'s 95% interval is not two numbers"
    return None


def summary_problems(data: Any, config: StudyConfig, reps: int) -> list[str]:
    """Why ``data`` is not a summary ``run_repetitions(config, reps)`` could give (empty when it could)."""
    if not isinstance(data, dict):
        return [f"its summary is a {type(data).__name__}, not an object"]
    names = [f.name for f in fields(StudySummary) if f.name != "extra"]
    missing = [n for n in names if n not in data]
    if missing:
        return [f"its summary lacks {missing[:5]}"]
    lo, hi = return_bounds(config)
    sched = config.schedule
    expect = {"method": config.optimiser.method, "space": config.policy.space, "schedule": sched.label,
              "participants": sched.total_participants, "reps": int(reps), "seed": config.seed}
    for name, want in expect.items():
        if data[name] != want or type(data[name]) is not type(want):
            return [f"its {name} is {str(data[name])[:60]!r}, not this config's {want!r}"]
    for name in ("name", "prior_mode"):
        if not isinstance(data[name], str):
            return [f"its {name} is not a text"]
    for metric in _METRICS:
        bounds = (0.0, 1.0) if metric == "disengagement_rate" else (lo, hi)
        problem = _mean_se_problem(metric, data[metric], reps, *bounds)
        if problem:
            return [problem]
    mix = data["action_mix"]
    if not (isinstance(mix, list) and len(mix) == 4 and all(_number(v, 0.0, 1.0) for v in mix)
            and (abs(math.fsum(mix) - 1.0) <= 1e-6 or math.fsum(mix) == 0.0)):
        return ["its action_mix is not four shares in [0, 1] that add up to 1"]
    per_round = data["per_round_mean_return"]
    if not (isinstance(per_round, list) and len(per_round) == sched.num_rounds
            and all(_number(v, lo, hi) for v in per_round)):
        return [f"its per_round_mean_return is not {sched.num_rounds} returns in {lo:.6g} .. {hi:.6g}"]
    if data["optimal_return"] is not None and not _number(data["optimal_return"], lo, hi):
        return [f"its optimal_return {data['optimal_return']!r} is outside {lo:.6g} .. {hi:.6g}"]
    for name in ("wall_seconds", "seconds_per_study"):
        if not _number(data[name], 0.0, 1e9):
            return [f"its {name} {data[name]!r} is not a duration"]
    ceiling = data.get("class_ceiling")
    if ceiling is not None:
        if not isinstance(ceiling, dict) or not all(_number(ceiling.get(k), lo, hi) for k in ("value", "study_bound")):
            return ["its class_ceiling is not a return in the plausible range"]
    return []


def ceiling_problems(data: Any, config: StudyConfig, settings: CeilingSettings) -> list[str]:
    """Why ``data`` is not a class ceiling ``class_ceiling(config, settings)`` could give (empty when it could)."""
    if not isinstance(data, dict):
        return [f"its class ceiling is a {type(data).__name__}, not an object"]
    names = {f.name for f in fields(ClassCeiling)}
    if set(data) != names:
        return [f"its class ceiling has the fields {sorted(data)[:12]}, not {sorted(names)}"]
    lo, hi = return_bounds(config)
    for name in ("value", "mrt_mean", "sobol_mean"):
        if not _number(data[name], lo, hi):
            return [f"its {name} {data[name]!r} is outside the plausible range {lo:.6g} .. {hi:.6g} (or not a number)"]
    if not _number(data["se"], 0.0, hi - lo):
        return [f"its standard error {data['se']!r} is not a number in 0 .. {hi - lo:.6g}"]
    draws = data["per_draw"]
    if not (isinstance(draws, list) and len(draws) == settings.mrt_draws and all(_number(v, lo, hi) for v in draws)):
        return [f"its per_draw is not {settings.mrt_draws} returns in {lo:.6g} .. {hi:.6g}"]
    if not _close(float(data["value"]), math.fsum(draws) / len(draws), hi):
        return [f"its value {data['value']!r} is not the mean of its per-draw values"]
    if not _integer(data["evaluations"]) or data["evaluations"] < 1:
        return [f"its evaluations {data['evaluations']!r} is not a positive count"]
    if data["settings"] != asdict(settings):
        return ["its search settings are not the ones asked for"]
    space = make_space(config.policy)
    values = data["values"]
    if not isinstance(values, dict) or list(values) != list(space.names):
        return [f"its parameters are not the space's {list(space.names)}"]
    for (name, value), low, high in zip(values.items(), space.lower.tolist(), space.upper.tolist()):
        if not _number(value, low - 1e-9 * max(1.0, abs(low)), high + 1e-9 * max(1.0, abs(high))):
            return [f"its parameter {name} = {value!r} is outside the space's {low:g} .. {high:g}"]
    return []
