"""Repetitions of a simulated study in worker processes, with results that do not depend on the workers.

:func:`run_repetitions` runs repetitions ``0..n-1`` of one design; :func:`map_in_processes` is the
process pool behind it (one torch thread per worker: the GP algebra is small, and more threads
only oversubscribe the cores). Every random draw of a repetition is seeded from ``(seed,
repetition, round, stream)``, so results are identical bit for bit whatever the number of workers.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor, as_completed

from ..config import StudyConfig
from ..numerics import use_engine_threads_in_process
from ..study.results import StudyResult
from .stepper import run_study


def _worker_init() -> None:
    use_engine_threads_in_process()


def _run_one(args: tuple[str, int]) -> StudyResult:
    config_json, repetition = args
    return run_study(StudyConfig.from_json(config_json), repetition)


def default_workers(repetitions: int) -> int:
    return max(1, min(repetitions, os.cpu_count() or 1))


def map_in_processes(fn, items: list, workers: int | None = None, on_done=None) -> list:
    """``[fn(item) for item in items]`` in worker processes (one torch thread each), in order.

    ``fn`` must be a module-level function; ``workers=1`` (or one item) runs in this process.
    ``on_done(result)`` is called as each item finishes.
    """
    # never more processes than items or cores, however many were asked for
    workers = min(default_workers(len(items)), default_workers(len(items)) if workers is None else max(1, int(workers)))
    if workers == 1 or len(items) <= 1:
        out = []
        for item in items:
            out.append(fn(item))
            if on_done is not None:
                on_done(out[-1])
        return out
    # fork keeps start-up cheap and works from any __main__
    ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
    results: dict[int, object] = {}
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init) as pool:
        futures = {pool.submit(fn, item): k for k, item in enumerate(items)}
        for fut in as_completed(futures):
            res = fut.result()
            results[futures[fut]] = res
            if on_done is not None:
                on_done(res)
    return [results[k] for k in range(len(items))]


def run_repetitions(config: StudyConfig, repetitions: int | None = None, workers: int | None = None,
                    on_done=None) -> list[StudyResult]:
    """Run repetitions ``0..n-1`` in worker processes (``workers=1`` runs them in this process).

    Results come back ordered by repetition; they do not depend on ``workers``.
    ``on_done(result)`` is called as each repetition finishes.
    """
    n = config.repetitions if repetitions is None else int(repetitions)
    payload = config.to_json()
    return map_in_processes(_run_one, [(payload, r) for r in range(n)], workers, on_done)


def returns_by_mrt_size(config: StudyConfig, sizes: list[int], repetitions: int, workers: int | None = None,
                        on_size=None) -> list[dict]:
    """The study-average return of ``config`` with an MRT of each size (the ``schedule.mrt_size`` vary-curve).

    One record per size: ``participants``, ``study_average_return`` (the mean over ``repetitions``) and
    ``se`` (None for a single repetition); ``on_size(record)`` is called as each size finishes.
    """
    from ..study.summary import MeanSE

    out = []
    for n in sizes:
        res = run_repetitions(config.with_overrides(schedule={"mrt_size": int(n)}), repetitions, workers=workers)
        m = MeanSE.of([float(r.metrics["study_average_return"]) for r in res])
        out.append({"participants": int(n), "study_average_return": m.mean, "se": m.se if m.n > 1 else None})
        if on_size is not None:
            on_size(out[-1])
    return out
