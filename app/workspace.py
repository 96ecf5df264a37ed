"""Personal workspaces: the designs each person keeps on the server, in a folder of their own.

``$BOTS_WORKSPACES_DIR`` (default ``./workspaces``) holds one folder per person, named by a hash
of the person's id (the signed-in ``SUBJECT at ISSUER``, or the local user), with ``person.json``
(who it is) and ``designs/NAME.toml`` - each a study config as ``bots run`` reads it, written
atomically. A person sees and opens only their own folder; what they share is a link (the design
itself travels in the URL, a run by its id), which others open for reading. No streamlit import.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

from bots_engine.common import slug
from bots_engine.config import ConfigError, StudyConfig
from bots_engine.storage.identity import Person

WORKSPACES_ENV = "BOTS_WORKSPACES_DIR"
MAX_DESIGNS = 200  # per person
MAX_NAME = 80


class WorkspaceError(ValueError):
    """A workspace operation refused, in words (the name, the limit)."""


@dataclass(frozen=True)
class SavedDesign:
    name: str  # the file stem
    path: Path
    saved: float  # modification time (seconds since the epoch)


def root() -> Path:
    return Path(os.environ.get(WORKSPACES_ENV) or "workspaces").expanduser()


def folder(person: Person, base: Path | None = None) -> Path:
    """``person``'s folder (not created): ``<root>/<24 hex digits of sha256(id)>``."""
    return (base or root()) / hashlib.sha256(person.id.encode("utf-8")).hexdigest()[:24]


def designs(person: Person, base: Path | None = None) -> list[SavedDesign]:
    """``person``'s saved designs, the newest first."""
    d = folder(person, base) / "designs"
    if not d.is_dir():
        return []
    out = [SavedDesign(p.stem, p, p.stat().st_mtime) for p in d.glob("*.toml") if p.is_file() and not p.is_symlink()]
    return sorted(out, key=lambda s: (-s.saved, s.name))


def save_design(person: Person, name: str, config: StudyConfig, base: Path | None = None) -> SavedDesign:
    """Keep ``config`` as ``name`` in ``person``'s workspace (replacing a design of that name); atomic."""
    stem = slug(str(name).strip()[:MAX_NAME], default="")
    if not stem or stem.startswith("."):
        raise WorkspaceError(f"a saved design needs a name of 1 to {MAX_NAME} letters, digits, '-' or '_'; got "
                             f"{str(name)[:60]!r}")
    home = folder(person, base)
    d = home / "designs"
    d.mkdir(parents=True, exist_ok=True)
    target = d / f"{stem}.toml"
    if not target.exists() and len(designs(person, base)) >= MAX_DESIGNS:
        raise WorkspaceError(f"your workspace holds {MAX_DESIGNS} designs, the most it keeps; delete one first")
    who = home / "person.json"
    if not who.exists():
        _write(who, json.dumps({"id": person.id, "name": person.name}, indent=1).encode("utf-8"))
    _write(target, config.to_toml().encode("utf-8"))
    return SavedDesign(stem, target, target.stat().st_mtime)


def load_design(person: Person, name: str, base: Path | None = None) -> StudyConfig:
    """The saved design ``name`` of ``person`` (ConfigError naming the file if it no longer validates)."""
    match = [s for s in designs(person, base) if s.name == name]
    if not match:
        raise WorkspaceError(f"no saved design {name!r} in your workspace")
    try:
        return StudyConfig.from_toml(match[0].path)
    except ConfigError as exc:
        raise WorkspaceError(f"the saved design {name!r} no longer validates: " + "; ".join(exc.problems)) from None


def delete_design(person: Person, name: str, base: Path | None = None) -> None:
    match = [s for s in designs(person, base) if s.name == name]
    if not match:
        raise WorkspaceError(f"no saved design {name!r} in your workspace")
    match[0].path.unlink()


def _write(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
