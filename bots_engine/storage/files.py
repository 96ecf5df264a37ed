"""Files the engine writes for people and other programs: atomic, never through a planted link, confined to a folder.

Every file is written (:func:`bots_engine.common.atomic_open`) to a fresh temporary file created exclusively
(``O_EXCL``, by :func:`tempfile.mkstemp`) in the target's own folder and renamed over the target when complete, so
a reader never sees half a file, a crash leaves at most a stray temporary file, and a symbolic link
planted under the temporary or the target name cannot redirect the write elsewhere (a target that
*is* a symbolic link is refused). A full disk is a :class:`StoreError` saying so (the target
untouched). :func:`inside` refuses any path that would resolve outside the output folder. CSV
floats are written exactly (``repr``) and None as an empty cell.
"""

from __future__ import annotations

import contextlib
import csv
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np

from .. import common
from .store import StoreError, disk_full, disk_message, is_within


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "w") -> Iterator[IO]:
    """A new file's handle (``"w"`` text as UTF-8, ``"wb"`` bytes) that replaces ``path`` only when the block succeeds.

    :func:`bots_engine.common.atomic_open` after refusing a symbolic link or a folder as the target;
    a full disk is a :class:`StoreError` saying so (an older file there is kept as it was).
    """
    path = Path(path)
    if path.is_symlink():
        raise StoreError(f"refusing to write {path}: it is a symbolic link (remove it, or write somewhere else)")
    if path.is_dir():
        raise StoreError(f"refusing to write {path}: it is a folder")
    older = path.exists()

    def full_disk(exc: Exception) -> StoreError | None:
        if not (isinstance(exc, OSError) and disk_full(exc)):
            return None
        return StoreError(disk_message(path, exc, "the file was not written" +
                                       (" (an older one there is kept)" if older else "")))

    with common.atomic_open(path, mode, on_error=full_disk) as fh:
        yield fh


def _cell(value: Any) -> Any:
    if value is None:
        return ""
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    return value


def write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> Path:
    """Write a CSV atomically; floats exact (``repr``), None as empty."""
    with atomic_open(path) as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(header)
        w.writerows([_cell(v) for v in row] for row in rows)
    return path


def write_text(path: Path, text: str | bytes) -> Path:
    """Write text (UTF-8) or bytes atomically."""
    with atomic_open(path, "wb") as fh:
        fh.write(text if isinstance(text, bytes) else text.encode("utf-8"))
    return path


def inside(out: Path, *parts: str) -> Path:
    """``out/parts...``, refusing a symbolic link and anything that would resolve outside ``out``."""
    path = out.joinpath(*parts)
    if path.is_symlink():
        raise StoreError(f"refusing to write {path}: it is a symbolic link (a planted link could redirect the write); "
                         "remove it and try again")
    if not is_within(path, out):
        raise StoreError(f"refusing to write {path}: outside the output folder {out}")
    return path


def logs_dir(db_path: str | Path) -> Path:
    """Folder for simulated logs of a store: ``<db>.logs`` next to the store file."""
    db = Path(db_path)
    return db.with_name(db.name + ".logs")
