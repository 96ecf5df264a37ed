"""Long computations of the dashboard as background jobs, kept on the server by id - not in a browser session.

A :class:`Job` goes on while the user looks at other pages, and a browser reload finds it again: the
page puts the job's id in the URL (``?run=...``) and :func:`get` returns the job from the
server-wide registry. The job itself holds only plain results; the pages read them on every rerun.

Where it computes: a job's :meth:`Job.work` runs in one of the server's worker processes
(:mod:`app.workers`), never in the web server - a copy of the job object is sent there, and what
its ``work`` sets (``done``, ``detail``, ``total`` and the fields the class lists in ``published``;
lists are sent as their new items) comes back through a Dask queue at every checkpoint and at the
end, where a thread of the server applies it to the job the pages read. A worker runs one job at a
time, so jobs cannot change each other's random seeds or thread settings. A job with ``remote =
False`` (a sweep, which only hands tasks to the cluster) runs its ``work`` in a server thread.

Stop is cooperative: :meth:`Job.request_stop` sets a flag (a Dask event for a job in a worker) that
the job checks between rounds (``Job.checkpoint``), so what has finished is kept and the status says
where it stopped. An exception ends the job with status ``failed`` and a one-line message, keeping
what it had done. A job records the session that started it (``owner``): only that session may
stop it; anyone else who follows its link reads it.

No streamlit import here: the registry lives in this module, imported once per server process.
"""

from __future__ import annotations

import pickle
import threading
import time
import uuid
from dataclasses import dataclass, field
from typing import ClassVar

from bots_engine.storage import StoreError

MAX_JOBS = 64  # finished jobs kept per server process (the oldest finished ones are dropped first)
KEEP_FINISHED_S = 6 * 3600  # a finished job (and its results) is dropped this long after it ended
MAX_RUNNING_PER_SESSION = 4  # jobs one browser session may have running at once


class TooManyJobs(Exception):
    """A session asked for more running jobs than :data:`MAX_RUNNING_PER_SESSION`; the message says what to do."""
POLL_S = 0.2  # how often the server reads what a job in a worker has sent
PUBLISH_EVERY_S = 0.25  # a job in a worker sends its progress at most this often (new results at once)


class StopRequested(Exception):
    """Raised inside a job's work at a checkpoint after Stop was clicked."""


@dataclass
class Job:
    """A background computation: ``work()`` (in a subclass) runs in a thread; progress is ``done`` of ``total``."""

    remote: ClassVar[bool] = True  # work() runs in a worker process (app.workers), not in the server
    published: ClassVar[tuple[str, ...]] = ()  # fields work() sets that the server's copy receives

    kind: str = "job"
    id: str = field(default_factory=lambda: uuid.uuid4().hex[:12])
    owner: str = ""  # the session that started the job: only it may stop the job
    status: str = "new"  # new | running | stopped | failed | finished
    message: str = ""  # why it failed
    detail: str = ""  # what it is doing now, in words
    done: int = 0
    total: int = 1
    started: float = field(default_factory=time.time)
    finished_at: float | None = None

    def __post_init__(self) -> None:
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._remote_stop = None  # the Dask event a job in a worker checks
        self._channel = None  # in the worker: (queue, stop event)
        self._sent: dict = {}
        self._last_publish = 0.0

    def __getstate__(self) -> dict:  # what is sent to a worker: the fields, not the server's thread and locks
        state = dict(self.__dict__)
        for k in ("_stop", "_thread", "_remote_stop", "_channel"):
            state.pop(k, None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._stop, self._thread, self._remote_stop, self._channel = threading.Event(), None, None, None

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> Job:
        self.status = "running"
        self.started = time.time()
        target = self._run_remote if self.remote else self._run
        self._thread = threading.Thread(target=target, name=f"bots-{self.kind}-{self.id}", daemon=True)
        self._thread.start()
        return self

    def _run_remote(self) -> None:
        """In a server thread: run ``work`` in a worker process and apply what it sends to this object."""
        from dask.distributed import Event, Queue

        from app import workers

        try:
            c = workers.client()
            queue = Queue(f"bots-job-{self.id}", client=c)
            self._remote_stop = Event(f"bots-stop-{self.id}", client=c)
            if self._stop.is_set():
                self._remote_stop.set()
            future = c.submit(_work_in_worker, self, pure=False, key=f"bots-{self.kind}-{self.id}")
            while True:  # a non-blocking read (a blocking one logs a traceback in the scheduler on its timeout)
                finished = future.done()
                for item in queue.get(batch=True):
                    self._apply(item)
                if finished:
                    break
                time.sleep(POLL_S)
            self.status, self.message = future.result()
            self.on_server_finish()
            queue.close()  # the scheduler forgets the queue and the event once both ends let go
            self._remote_stop.clear()
        except Exception as exc:  # the cluster itself failed (a worker died, it could not start)
            self.status, self.message = "failed", one_line(exc)
        finally:
            self.finished_at = time.time()

    def _apply(self, item: bytes) -> None:
        for op, name, value in pickle.loads(item):
            if op == "extend":
                getattr(self, name).extend(value)
            else:
                setattr(self, name, value)

    def _publish(self, force: bool = False) -> None:
        """In the worker: send the fields that changed since the last send (lists: their new items).

        Progress alone is sent at most every :data:`PUBLISH_EVERY_S`; new items of a list (a finished
        round, a repetition) at once.
        """
        if self._channel is None:
            return
        ops, marks = [], {}
        for name in ("done", "total", "detail", *self.published):
            value = getattr(self, name)
            if isinstance(value, list):
                sent = self._sent.get(name, 0)
                if len(value) > sent:
                    ops.append(("extend", name, value[sent:]))
                    marks[name] = len(value)
            else:
                last = self._sent.get(name, _UNSENT)
                plain = isinstance(value, (int, float, str, bool)) and type(value) is type(last)
                if not (value is last or (plain and value == last)):
                    ops.append(("set", name, value))
                    marks[name] = value
        now = time.monotonic()
        grew = any(op == "extend" for op, _, _ in ops)
        if ops and (force or grew or now - self._last_publish >= PUBLISH_EVERY_S):
            self._channel[0].put(pickle.dumps(ops))
            self._sent.update(marks)
            self._last_publish = now

    def _run(self) -> None:
        try:
            self.work()
        except StopRequested:
            self.status = "stopped"
        except Exception as exc:  # the page shows one readable line; what finished is kept
            self.status, self.message = "failed", one_line(exc)
        else:
            self.status = "stopped" if self._stop.is_set() and self.done < self.total else "finished"
        finally:
            self.finished_at = time.time()

    def work(self) -> None:  # pragma: no cover - every job kind defines it
        raise NotImplementedError

    def on_server_finish(self) -> None:
        """Called in the server once a job that ran in a worker has ended (what the server learns from it)."""

    def request_stop(self) -> None:
        self._stop.set()
        if self._remote_stop is not None:
            try:
                self._remote_stop.set()
            except Exception:  # noqa: BLE001 - the job has just ended
                pass

    def _poll_stop(self, throttled: bool) -> None:
        """In the worker: has the server asked this job to stop? (``throttled``: ask at most every 0.25 s)."""
        if self._channel is None or self._stop.is_set():
            return
        now = time.monotonic()
        if throttled and now - getattr(self, "_last_stop_check", 0.0) < PUBLISH_EVERY_S:
            return
        self._last_stop_check = now
        if self._channel[1].is_set():
            self._stop.set()

    @property
    def stop_requested(self) -> bool:
        self._poll_stop(throttled=True)
        return self._stop.is_set()

    def checkpoint(self, frequent: bool = False) -> None:
        """Called by ``work`` between units of work: send progress, and stop here if Stop was clicked.

        ``frequent``: a checkpoint called many times a second (an episode of a toy MDP) asks the
        server about Stop at most every 0.25 s; others (a round, a repetition) ask every time.
        """
        self._publish()
        self._poll_stop(throttled=frequent)
        if self._stop.is_set():
            raise StopRequested

    def may_stop(self, session: str) -> bool:
        """Whether the session ``session`` may stop this job (the one that started it)."""
        return not self.owner or self.owner == session

    def join(self, timeout: float | None = None) -> None:
        if self._thread is not None:
            self._thread.join(timeout)

    # ------------------------------------------------------------------ progress
    @property
    def running(self) -> bool:
        return self.status == "running"

    @property
    def elapsed(self) -> float:
        return (self.finished_at or time.time()) - self.started

    @property
    def fraction(self) -> float:
        return min(1.0, self.done / self.total) if self.total else 1.0

    def eta_seconds(self) -> float | None:
        """Seconds left at the pace so far (None before the first unit has finished)."""
        if not self.running or self.done <= 0:
            return None
        return self.elapsed / self.done * max(0, self.total - self.done)


_UNSENT = object()


def _work_in_worker(job: Job) -> tuple[str, str]:
    """Runs in a worker process: ``job.work()``, its progress sent back; the job's final (status, message)."""
    from dask.distributed import Event, Queue, get_client

    c = get_client()
    job._channel = (Queue(f"bots-job-{job.id}", client=c), Event(f"bots-stop-{job.id}", client=c))
    job._sent, job._last_publish = {}, 0.0
    status, message = "finished", ""
    try:
        if job._channel[1].is_set():
            raise StopRequested
        job.work()
    except StopRequested:
        status = "stopped"
    except Exception as exc:  # the page shows one readable line; what finished is kept
        status, message = "failed", one_line(exc)
    else:
        status = "stopped" if job._stop.is_set() and job.done < job.total else "finished"
    job._publish(force=True)
    job._channel[0].close()
    return status, message


_LOCK = threading.Lock()
_JOBS: dict[str, Job] = {}


def register(job: Job) -> Job:
    """Keep ``job`` on the server and start it.

    Memory stays bounded over hours of use: finished jobs are dropped :data:`KEEP_FINISHED_S` after
    they ended, and the oldest finished ones beyond :data:`MAX_JOBS`. A session (``job.owner``) may
    have at most :data:`MAX_RUNNING_PER_SESSION` jobs running: one more is :class:`TooManyJobs`.
    """
    now = time.time()
    with _LOCK:
        if job.owner:
            mine = [j for j in _JOBS.values() if j.running and j.owner == job.owner]
            if len(mine) >= MAX_RUNNING_PER_SESSION:
                raise TooManyJobs(f"{len(mine)} of your jobs are running ({', '.join(sorted(j.kind for j in mine))}), "
                                  f"the most one session may have at once; stop one or wait for one to finish")
        for old in [j for j in _JOBS.values() if not j.running and j.finished_at is not None
                    and now - j.finished_at > KEEP_FINISHED_S]:
            _JOBS.pop(old.id, None)
        _JOBS[job.id] = job
        finished = sorted((j for j in _JOBS.values() if not j.running), key=lambda j: j.started)
        for old in finished[: max(0, len(_JOBS) - MAX_JOBS)]:
            _JOBS.pop(old.id, None)
    return job.start()


def get(job_id: str | None, kind: str | None = None) -> Job | None:
    """The job with this id (and kind), or None when this server has none (never started, or restarted since)."""
    if not job_id:
        return None
    job = _JOBS.get(str(job_id))
    return job if job is not None and (kind is None or job.kind == kind) else None


def all_jobs() -> list[Job]:
    with _LOCK:
        return list(_JOBS.values())


def one_line(exc: BaseException) -> str:
    """A readable one-line message for an exception (no traceback)."""
    problems = getattr(exc, "problems", None)
    if problems:
        return "; ".join(problems)
    text = " ".join(str(exc).split())
    if isinstance(exc, (StoreError, ValueError, RuntimeError, OSError)) and text:
        return text
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def format_duration(seconds: float | None) -> str:
    """``45 s``, ``3.2 min``, ``1.5 h``."""
    if seconds is None:
        return "unknown"
    if seconds < 90:
        return f"{seconds:,.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:,.1f} min"
    return f"{seconds / 3600:,.1f} h"
