"""Small things the whole engine shares: the one atomic file write, the UTC timestamp, the presets folder, the seed streams.

* :func:`atomic_open` / :func:`write_atomic` - every file the engine writes for people or other
  programs (exports, reports, sweep tables, cache entries) goes through a fresh temporary file
  created exclusively (``O_EXCL``, by :func:`tempfile.mkstemp`) in the target's own folder,
  flushed and ``fsync``-ed, then renamed over the target (:func:`os.replace`): a reader never sees
  half a file, a failure removes the temporary file and leaves an older target as it was. A full
  disk is the caller's own error: ``on_error`` maps the exception (the store's ``StoreError``,
  the sweeps' ``DiskFull``); without it the ``OSError`` is raised as it is.
* :func:`utc_now` - the one timestamp format of stores, audit events, bundles and sweeps.
* :func:`presets_dir` - ``$BOTS_PRESETS_DIR`` if set, else the checkout's ``presets/`` folder; the
  dashboard's preset picker and the sweeps' scenarios and presets both read it.
* :class:`SeedStream` - the streams of ``study.core.round_seed(seed, repetition, round, stream)``:
  every random draw of the engine comes from one of them, so no two uses share a stream.

Imports nothing of the engine (layer 0).
"""

from __future__ import annotations

import contextlib
import datetime as dt
import enum
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any, cast

PRESETS_ENV = "BOTS_PRESETS_DIR"

ErrorHook = Callable[[Exception], "BaseException | None"]


# ----------------------------------------------------------------------------- atomic writes
@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "w", *, on_error: ErrorHook | None = None,
                permissions: int | None = 0o644) -> Iterator[IO[Any]]:
    """A new file's handle (``"w"``: UTF-8 text, newlines untranslated; ``"wb"``: bytes) that replaces ``path``
    only when the block succeeds.

    The temporary file is created beside ``path`` (``.<name>.<random>.tmp``), flushed and synced
    to disk, given ``permissions`` (``None`` keeps :func:`tempfile.mkstemp`'s owner-only 0600) and
    renamed over ``path``. On any failure - creating it, the block, the write, the rename - it is
    removed; then ``on_error(exc)``, if given, may return the exception to raise instead (an
    ``Exception`` only: an interrupt is raised as it is).
    """
    path = Path(path)
    tmp: str | None = None
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        with os.fdopen(fd, mode, **cast("dict[str, Any]", {"encoding": "utf-8", "newline": ""} if "b" not in mode else {})) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        if permissions is not None:
            os.chmod(tmp, permissions)
        os.replace(tmp, path)
    except BaseException as exc:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        mapped = on_error(exc) if on_error is not None and isinstance(exc, Exception) else None
        if mapped is not None:
            raise mapped from None
        raise


def write_atomic(path: str | Path, write: Callable[[IO[Any]], Any], *, binary: bool = False,
                 on_error: ErrorHook | None = None, permissions: int | None = 0o644) -> Path:
    """Write ``path`` through ``write(file)`` with :func:`atomic_open`; returns ``path``."""
    with atomic_open(path, "wb" if binary else "w", on_error=on_error, permissions=permissions) as fh:
        write(fh)
    return Path(path)


# ----------------------------------------------------------------------------- time, folders
def utc_now() -> str:
    """The current UTC time, ISO 8601 with a ``Z`` suffix (second resolution)."""
    return dt.datetime.now(dt.UTC).replace(microsecond=0).isoformat().replace("+00:00", "Z")


def presets_dir() -> Path:
    """``$BOTS_PRESETS_DIR`` if set, else the ``presets/`` folder of this checkout."""
    env = os.environ.get(PRESETS_ENV)
    return Path(env).expanduser() if env else Path(__file__).resolve().parents[1] / "presets"


# ----------------------------------------------------------------------------- seed streams
class SeedStream(enum.IntEnum):
    """The ``stream`` argument of ``round_seed``: one per kind of random draw (the values are the seeds' history)."""

    ASK = 0  # a round's proposal: the MRT's randomisation, the Sobol points, the acquisition's torch seed
    SIMULATION = 1  # a simulated cohort: its dynamics and its policy's draws (also the recommendation's scoring)
    AGENT = 2  # a deep-RL agent's initial weights and its torch generator
    INTERVAL = 3  # the recommendation's interval bootstrap
    CEILING = 4  # the class-ceiling search
    TOY_TS = 11  # the toy-MDP demonstration: Thompson sampling
    TOY_BOTS = 12  # ... BOTS
    TOY_Q = 13  # ... Q-learning
    TOY_BOTS_EVAL = 14  # ... the evaluation of BOTS's recommended bias


def slug(name: str, default: str = "design") -> str:
    """A design or study name as a file-name stem: letters, digits, ``-`` and ``_`` kept, anything else ``_``."""
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in str(name)) or default
