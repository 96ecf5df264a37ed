"""Run a sweep's tasks on Dask distributed - a LocalCluster on this machine, or any cluster by its address.

    result = run_sweep(read_sweep("presets/sweeps/smoke.toml"), "runs/smoke")            # local, one worker per core
    result = run_sweep(sweep, "runs/smoke", scheduler="tcp://10.0.0.5:8786")           # an existing cluster
    result = run_sweep(sweep, "runs/smoke", scheduler="gpu")     # a scheduler configured by name (.schedulers)

By default a ``LocalCluster`` is started: worker *processes*, one thread each (the engine's numerics
are single-threaded by design), one worker per core or ``workers``, listening on 127.0.0.1 only.
With ``scheduler`` the same code runs on an existing Dask cluster (``dask scheduler`` and ``dask
worker`` by hand, dask-jobqueue on a batch system, Kubernetes) whose workers have this bots-engine
installed; nothing else changes. Tasks that are already in the sweep folder are skipped; each task
is recorded the moment it finishes (:mod:`.store`), so a killed sweep resumes where it was. A task
that raises is recorded as failed with its error and the sweep goes on; a task whose worker was lost
is given to another worker by the cluster (and each task may be retried :data:`RETRIES` time(s)).

The folder is locked while a sweep runs (a second sweep on it is refused), a damaged results file
is moved aside keeping its valid rows (:mod:`.store`), and a scheduler is checked before it is
trusted (:mod:`.schedulers`: connecting to a scheduler lets it run code here). A local cluster
that cannot start, a scheduler without workers and a full disk are each one message.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import cast

from ..config import ConfigError
from .analysis import row_checker, write_tables
from .schedulers import connect, resolve
from .spec import Sweep
from .store import SweepResults
from .tasks import run_task

DEATH_TIMEOUT_S = 20  # local workers whose sweep process has died stop on their own after this
RETRIES = 1  # a task that raised, or whose worker was lost, is tried once more by the cluster
CONNECT_TIMEOUT_S = 10.0
log = logging.getLogger(__name__)


class ClusterError(ConfigError):
    """The Dask cluster could not be started or used (one message, no traceback)."""


@dataclass
class Progress:
    """Where a running sweep stands (handed to ``on_progress`` after every finished task)."""

    done: int  # tasks finished in this run
    total: int  # tasks to run in this run
    skipped: int  # tasks found finished in the folder
    failed: int
    elapsed: float
    dashboard: str | None = None

    @property
    def eta_seconds(self) -> float | None:
        return None if self.done == 0 else self.elapsed / self.done * (self.total - self.done)


@dataclass
class SweepOutcome:
    folder: Path
    tasks: int  # tasks in the grid
    unique: int  # distinct tasks (identical settings share one)
    skipped: int  # found finished
    ran: int
    failed: int
    seconds: float
    workers: int
    dashboard: str | None
    tables: list[Path] = field(default_factory=list)
    task_seconds: float = 0.0  # the tasks' own time, summed
    warnings: list[str] = field(default_factory=list)  # e.g. a damaged results file moved aside


WORKER_CONFIG = {"distributed.worker.profile.enabled": False}  # Dask settings of the local cluster's workers


def local_cluster(workers: int):
    """A LocalCluster on 127.0.0.1: ``workers`` processes, one thread each, that stop when their parent dies.

    Its own log is silenced below CRITICAL: a task's error is recorded with the task, and what is left
    (a heartbeat that misses the scheduler while the cluster shuts down) is noise to a sweep's user.

    Worker processes are *spawned*, and a spawned child re-imports the parent's ``__main__`` - a
    script (a Streamlit page, a test) that must not run in a worker; it is hidden while they start
    (the tasks need nothing from it: :func:`.tasks.run_task` is a module of the installed package).

    The workers' statistical profiler is off (:data:`WORKER_CONFIG`): it samples every thread's stack
    100 times a second and keeps the trees, which grew a worker by about 1.5 MB per dashboard run
    (``benchmarks/results/app_load_memory.json``) and took its share of the two cores.
    """
    import sys
    import types

    import dask
    from dask.distributed import LocalCluster

    main = sys.modules.get("__main__")
    sys.modules["__main__"] = types.ModuleType("__main__")
    try:
        with dask.config.set(WORKER_CONFIG):  # the nannies hand their config to the worker processes they start
            return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                                dashboard_address="127.0.0.1:0", silence_logs=logging.CRITICAL,
                                death_timeout=DEATH_TIMEOUT_S)
    except Exception as exc:  # noqa: BLE001 - e.g. "Nanny failed to start" when a worker process dies while starting
        raise ClusterError([f"the local Dask cluster could not start ({type(exc).__name__}: "
                            f"{' '.join(str(exc).split())[:160]}); run the same command again, or with fewer --workers "
                            "- if it keeps failing, check that worker processes can start here (memory, process limits, "
                            "a worker preload in the Dask config)"]) from None
    finally:
        sys.modules["__main__"] = cast(types.ModuleType, main)  # put back as it was


def _client(workers: int | None, scheduler: str | None, todo: int):
    from dask.distributed import Client

    if scheduler:
        _, address = resolve(scheduler)
        client = connect(address, CONNECT_TIMEOUT_S)
        try:
            client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
        except Exception:  # noqa: BLE001 - a timeout, or the scheduler went away
            client.close()
            raise ClusterError([f"the Dask scheduler at {address} has no workers (none joined within "
                                f"{CONNECT_TIMEOUT_S:g} s); start them with `dask worker {address}`"]) from None
        return client, None, len(client.scheduler_info().get("workers", {})) or 1
    n = workers if workers is not None else (os.cpu_count() or 1)
    if n < 1:
        raise ConfigError([f"--workers: must be 1 or more, got {n}"])
    n = max(1, min(n, os.cpu_count() or 1, todo))
    cluster = local_cluster(n)
    try:
        return Client(cluster), cluster, n
    except Exception as exc:  # noqa: BLE001
        cluster.close()
        raise ClusterError([f"the local Dask cluster started but cannot be used ({type(exc).__name__}: "
                            f"{' '.join(str(exc).split())[:160]}); run the same command again"]) from None


def run_sweep(sweep: Sweep, folder: str | Path, workers: int | None = None, scheduler: str | None = None,
              on_progress: Callable[[Progress], None] | None = None, client=None,
              stop: Callable[[], bool] | None = None, on_start: Callable[[Progress], None] | None = None,
              on_warning: Callable[[str], None] | None = None) -> SweepOutcome:
    """Run every task of ``sweep`` that ``folder`` does not hold yet, then write its tables there.

    ``client`` is an existing ``dask.distributed.Client`` to use (the dashboard keeps one per
    process); ``scheduler`` a configured scheduler name or an address (:func:`.schedulers.resolve`);
    ``on_start(progress)`` is called once the cluster is up (its dashboard address known),
    ``on_progress(progress)`` after every finished task; ``stop()`` returning True ends the run
    (what has finished is recorded); ``on_warning(message)`` for what the user should know (a
    damaged results file moved aside; also in :attr:`SweepOutcome.warnings`).

    Raises :class:`~.store.FolderLocked` while another sweep runs in ``folder``,
    :class:`~.store.ForeignResults` for a results file that is not a sweep's,
    :class:`~.store.DiskFull`, :class:`~.schedulers.SchedulerError` and :class:`ClusterError` - each
    a ``ConfigError`` with one message.
    """
    t0 = time.perf_counter()
    folder = Path(folder)
    notes: list[str] = []

    def warn(message: str) -> None:
        notes.append(message)
        (on_warning or log.warning)(message)

    n_workers, dashboard, cluster, own = 0, None, None, client is None
    unique: list[str] = []
    skipped = ran = failed = 0
    task_seconds = 0.0
    results = None
    try:
        if client is None and scheduler:  # an unusable scheduler is refused before the folder is touched
            client, cluster, n_workers = _client(workers, scheduler, len(sweep.tasks))
        results = SweepResults(folder, check=row_checker(sweep))
        if results.salvage is not None:
            warn(f"{results.path}: {results.salvage.message}")
        results.save_sweep(sweep.spec.name, sweep.text, sweep.source, str(sweep.base))
        done = results.done_keys()
        unique = list(dict.fromkeys(t.key for t in sweep.tasks))
        by_key = {t.key: t for t in sweep.tasks}
        todo = [k for k in unique if k not in done]
        skipped = len(unique) - len(todo)
        if todo:
            if client is None:
                client, cluster, n_workers = _client(workers, scheduler, len(todo))
            elif not n_workers:
                n_workers = len(client.scheduler_info().get("workers", {})) or 1
            dashboard = getattr(client, "dashboard_link", None)
            if on_start is not None:
                on_start(Progress(0, len(todo), skipped, 0, time.perf_counter() - t0, dashboard))
            ran, failed, task_seconds = _run(client, results, by_key, todo, skipped, t0, dashboard, on_progress, stop)
        elif on_start is not None:
            on_start(Progress(0, 0, skipped, 0, time.perf_counter() - t0, None))
        if own and client is not None:  # the cluster is not needed for the tables
            client.close()
            client = None
            if cluster is not None:
                cluster.close()
                cluster = None
        tables = write_tables(sweep, results, folder)
    finally:
        if own and client is not None:
            client.close()
        if own and cluster is not None:
            cluster.close()
        if results is not None:
            results.close()
    return SweepOutcome(folder, len(sweep.tasks), len(unique), skipped, ran, failed, time.perf_counter() - t0,
                        n_workers, dashboard, tables, task_seconds, notes)


def _run(client, results: SweepResults, by_key: dict, todo: list[str], skipped: int, t0: float, dashboard,
         on_progress, stop) -> tuple[int, int, float]:
    from dask.distributed import as_completed

    futures = {client.submit(run_task, by_key[k].config.to_json(), by_key[k].repetition, key=f"bots-task-{k}",
                             pure=False, retries=RETRIES): k for k in todo}
    ran = failed = 0
    task_seconds = 0.0

    def cancel_rest() -> None:
        for other in futures:
            if not other.done():
                other.cancel()

    try:
        for fut in as_completed(list(futures), loop=client.loop):
            key = futures[fut]
            try:
                outcome = fut.result()
            except Exception as exc:  # the task raised (or its workers kept dying): recorded, the sweep goes on
                results.record(key, None, f"{type(exc).__name__}: {' '.join(str(exc).split())}")
                failed += 1
            else:
                results.record(key, outcome)
                task_seconds += float(outcome.get("seconds", 0.0))
            ran += 1
            if on_progress is not None:
                on_progress(Progress(ran, len(todo), skipped, failed, time.perf_counter() - t0, dashboard))
            if stop is not None and stop():
                cancel_rest()
                break
    except BaseException:  # a full disk, a closed pipe, Ctrl-C: what finished is recorded; nothing else runs
        cancel_rest()
        raise
    return ran, failed, task_seconds
