"""The dashboard's worker processes: every computation a page starts runs here, never in the web server.

One Dask ``LocalCluster`` per server process (worker *processes* with one thread each, on
127.0.0.1 only, started on first use) runs the simulations, comparisons, toy MDPs, a real
study's proposals, rehearsals and recordings, and the local scenario sweeps - the same machinery
``bots sweep`` uses. A worker process runs one task at a time, so a job's random seeds and thread
settings (process-wide in torch) can never be changed by another job: a result computed beside
other jobs is bit-identical to the same work alone (``tests/test_app_isolation.py``). When every
worker is busy, further work waits in the scheduler's queue.

``BOTS_APP_WORKERS`` sets the number of worker processes (default: one per core). No streamlit
import: the pool is module state, created once per server process.
"""

from __future__ import annotations

import os
import pickle
import threading
from collections.abc import Callable
from typing import Any

from app import serverstate

WORKERS_ENV = "BOTS_APP_WORKERS"

_LOCK = serverstate.kept("pool_lock", threading.Lock)
_POOL: dict[str, Any] = serverstate.kept("pool", dict)  # one cluster per server, even if this module is re-imported


class WorkerError(RuntimeError):
    """Work in a worker process failed with an error that could not be sent back as itself."""


def worker_count() -> int:
    """The number of worker processes the server is configured to start (``$BOTS_APP_WORKERS``, else the cores)."""
    raw = os.environ.get(WORKERS_ENV, "").strip()
    cores = os.cpu_count() or 1
    if not raw:
        return cores
    try:
        n = int(raw)
    except ValueError:
        raise WorkerError(f"${WORKERS_ENV}={raw!r}: must be a whole number of worker processes, 1 to {4 * cores}") \
            from None
    if not 1 <= n <= 4 * cores:
        raise WorkerError(f"${WORKERS_ENV}={n}: must be 1 to {4 * cores} worker processes")
    return n


def client():
    """The server's Dask client to its local cluster (started on first use; restarted if it was closed)."""
    from dask.distributed import Client

    from bots_engine.sweeps.runner import local_cluster

    with _LOCK:
        c = _POOL.get("client")
        if c is not None and c.status == "running":
            return c
        old = _POOL.pop("cluster", None)
        if old is not None:
            try:
                old.close()
            except Exception:  # noqa: BLE001 - a cluster that is already gone
                pass
        cluster = local_cluster(worker_count())
        c = Client(cluster)
        _POOL.update(client=c, cluster=cluster)
        return c


class DaskPool:
    """A Dask client (held in an object: Streamlit's cache refuses awaitables like a bare Client)."""

    def __init__(self, client):
        self.client = client


def remote_pool(address: str) -> DaskPool:
    """A client of a scheduler the operator configured (``sweeps.schedulers.connect`` checks the address, uses TLS)."""
    from bots_engine.sweeps.schedulers import connect

    return DaskPool(connect(address))


def shutdown() -> None:
    """Close the cluster (tests; a server closes it when its process ends)."""
    with _LOCK:
        c, cluster = _POOL.pop("client", None), _POOL.pop("cluster", None)
    for thing in (c, cluster):
        if thing is not None:
            try:
                thing.close()
            except Exception:  # noqa: BLE001
                pass


def _call(fn: Callable, args: tuple, kwargs: dict):
    """Runs in a worker: ``("ok", value)`` or ``("error", exception or message)`` - never raises."""
    try:
        return "ok", fn(*args, **kwargs)
    except BaseException as exc:  # noqa: BLE001 - sent back to the page as its own error
        try:
            pickle.loads(pickle.dumps(exc))
            return "error", exc
        except Exception:  # noqa: BLE001 - an exception that does not survive pickling: its words
            from app.jobs import one_line

            return "error", one_line(exc)


def run_sync(fn: Callable, *args, **kwargs):
    """``fn(*args, **kwargs)`` in a worker process, waiting for it; its exception is raised here as itself.

    A failure of the cluster itself (a worker killed, the cluster unable to start) is a
    :class:`WorkerError` in words.
    """
    try:
        status, value = client().submit(_call, fn, args, kwargs, pure=False).result()
    except WorkerError:
        raise
    except Exception as exc:  # noqa: BLE001 - the cluster, not the work, failed
        from app.jobs import one_line

        raise WorkerError(f"the server's worker processes could not run it ({one_line(exc)}); try again") from None
    if status == "ok":
        return value
    if isinstance(value, BaseException):
        raise value
    raise WorkerError(str(value))
