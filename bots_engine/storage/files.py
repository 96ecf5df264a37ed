"""Files a study store writes for people and other programs: atomic CSV and text writes, confined to a folder.

Every file is written to a temporary name in its target folder and renamed into place, so a
reader never sees half a file; :func:`inside` refuses any path that would resolve outside the
output folder. Floats are written exactly (``repr``) and None as an empty cell.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .store import StoreError, is_within


def _cell(value: Any) -> Any:
    if value is None:
        return ""
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    return value


def write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> Path:
    """Write a CSV atomically (temp file + rename); floats exact (``repr``), None as empty."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(header)
        w.writerows([_cell(v) for v in row] for row in rows)
    os.replace(tmp, path)
    return path


def write_text(path: Path, text: str | bytes) -> Path:
    """Write text (UTF-8) or bytes atomically."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(text if isinstance(text, bytes) else text.encode("utf-8"))
    os.replace(tmp, path)
    return path


def inside(out: Path, *parts: str) -> Path:
    """``out/parts...``, refusing anything that would resolve outside ``out``."""
    path = out.joinpath(*parts)
    if not is_within(path, out):
        raise StoreError(f"refusing to write {path}: outside the output folder {out}")
    return path


def logs_dir(db_path: str | Path) -> Path:
    """Folder for simulated logs of a store: ``<db>.logs`` next to the store file."""
    db = Path(db_path)
    return db.with_name(db.name + ".logs")
