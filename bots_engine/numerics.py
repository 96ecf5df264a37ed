"""The engine's numerical policy: how many CPU threads its computations use, whoever calls them.

The GP algebra, the acquisition optimisation and the cohort simulation work on small matrices
(hundreds of points, a handful of parameters). On such sizes extra threads cost far more in
start-up and contention than they save - one thread made a dashboard study 8-12 times faster than
the default - and threaded reductions can round differently from one thread count to the next. So
every engine entry point that computes (``Study.ask``, ``Study.recommend``, one round or the
finishing of a simulated study) runs under :func:`engine_threads`: torch and the BLAS / OpenMP
libraries numpy uses are limited to :data:`ENGINE_THREADS` thread(s) for the duration of the call
and restored afterwards. Parallelism comes from worker processes instead (one per core).

Torch's random generator and thread count are process-wide, so two computations in two threads of
one process would change each other's numbers. The same call therefore holds one process-wide
re-entrant lock: within a process, engine computations run one at a time, and a BOTS or TS study
stepped from several threads gives the numbers it gives alone (each call seeds from the study's
seed and round). Concurrency belongs in processes - the dashboard and sweeps run every job in a
worker process of their own (a deep-RL agent keeps torch's generator running between rounds, so
two of them must not share a process).
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TypeVar

import torch
from threadpoolctl import threadpool_limits

ENGINE_THREADS = 1

F = TypeVar("F", bound=Callable)

_ENGINE_LOCK = threading.RLock()  # one engine computation at a time per process (see the module's docstring)


@contextmanager
def engine_threads(threads: int = ENGINE_THREADS) -> Iterator[None]:
    """Run the block with ``threads`` torch and BLAS/OpenMP threads, restoring the caller's settings after.

    Holds the process's engine lock for the block (re-entrant: nested calls in one thread go on).
    """
    with _ENGINE_LOCK:
        yield from _limited(threads)


def _limited(threads: int) -> Iterator[None]:
    previous = torch.get_num_threads()
    if previous != threads:
        torch.set_num_threads(threads)
    try:
        with threadpool_limits(limits=threads):
            yield
    finally:
        if torch.get_num_threads() != previous:
            torch.set_num_threads(previous)


def use_engine_threads_in_process(threads: int = ENGINE_THREADS) -> None:
    """Set torch's thread count of the whole process to ``threads`` (a worker process, the ``bots`` command).

    For a process that does nothing but engine work: its torch computations outside
    :func:`engine_threads` blocks (and the setup of a worker pool) use the same one thread.
    """
    torch.set_num_threads(threads)


def with_engine_threads(fn: F) -> F:
    """Decorator: ``fn`` runs under :func:`engine_threads` (re-entrant: nested calls keep the same limit)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with engine_threads():
            return fn(*args, **kwargs)

    return wrapper  # type: ignore[return-value]
