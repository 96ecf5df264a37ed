"""What the server process keeps for its whole life: the job registry, the queue, the worker pool.

Streamlit's file watcher re-imports a module of ``app/`` when its file changes (a deployment updated
in place, a developer's edit). Module-level registries would then start empty - every running job
lost from its page, a second Dask cluster started beside the first. So they live in :func:`kept`, a
namespace registered in ``sys.modules`` under a name no file has: a re-import of a module finds
its state again. No streamlit import.
"""

from __future__ import annotations

import sys
import types
from collections.abc import Callable
from typing import Any

_NAME = "_bots_dashboard_server_state"


def kept(name: str, make: Callable[[], Any]) -> Any:
    """The server-lifetime value ``name`` (made by ``make()`` the first time in this process)."""
    holder = sys.modules.get(_NAME)
    if holder is None:
        holder = sys.modules.setdefault(_NAME, types.ModuleType(_NAME))
    if not hasattr(holder, name):
        setattr(holder, name, make())
    return getattr(holder, name)
