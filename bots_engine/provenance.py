"""What produced a result: the bots-engine version, a fingerprint of its source, and the versions of the packages behind it.

Stores, caches, bundles and reports stamp their contents with these, so a number can always be
traced to the code that computed it and reproduced with the same packages.
"""

from __future__ import annotations

import functools
import hashlib
import platform
import sqlite3
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

NUMERIC_PACKAGES = ("bots-engine", "torch", "botorch", "gpytorch", "numpy", "scipy", "pandas")


def package_version() -> str:
    """The installed bots-engine version (``"unknown"`` when run from a source tree without installing)."""
    try:
        return version("bots-engine")
    except PackageNotFoundError:
        return "unknown"


# the parts of the engine that determine a simulated result (not the tables, reports, stores or the CLI around them)
NUMERIC_SOURCES = ("config.py", "methods.py", "numerics.py", "features.py", "common.py", "environment", "policy",
                   "optimisation", "study", "baselines", "simulation", "sweeps/tasks.py")


@functools.lru_cache(maxsize=1)
def engine_fingerprint() -> str:
    """``<version>+<hash>``: the package version and a sha256 of the sources that compute results (once per process).

    The hash covers :data:`NUMERIC_SOURCES` only, so a change to a report or a chart does not make
    stored results look stale, while any change to what is simulated or optimised does.
    """
    root = Path(__file__).resolve().parent
    files = []
    for name in NUMERIC_SOURCES:
        target = root / name
        files += sorted(target.rglob("*.py")) if target.is_dir() else [target]
    digest = hashlib.sha256()
    for path in files:
        digest.update(path.relative_to(root).as_posix().encode("utf-8") + b"\0" + path.read_bytes() + b"\0")
    return f"{package_version()}+{digest.hexdigest()[:16]}"


def versions() -> dict[str, str]:
    """Versions of Python, SQLite and the packages that determine a study's numbers."""
    out = {"python": platform.python_version(), "sqlite": sqlite3.sqlite_version}
    for pkg in NUMERIC_PACKAGES:
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "not installed"
    out["engine_fingerprint"] = engine_fingerprint()
    return out
