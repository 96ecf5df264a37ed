"""Long computations of the dashboard as background jobs, kept on the server by id - not in a browser session.

A :class:`Job` runs in its own thread, so a simulated study (or a comparison, or the toy MDPs) goes on
while the user looks at other pages, and a browser reload finds it again: the page puts the job's id
in the URL (``?run=...``) and :func:`get` returns the job from the server-wide registry. The job
itself holds only plain results; the pages read them on every rerun and draw them.

Stop is cooperative: :meth:`Job.request_stop` sets a flag that the job checks between rounds
(``Job.checkpoint``), so what has finished is kept and the status says where it stopped. An
exception ends the job with status ``failed`` and a one-line message, keeping what it had done.

No streamlit import here: the registry lives in this module, imported once per server process.
"""

from __future__ import annotations

import threading
import time
import uuid
from dataclasses import dataclass, field

from bots_engine.storage import StoreError

MAX_JOBS = 64  # finished jobs kept per server process (the oldest finished ones are dropped first)


class StopRequested(Exception):
    """Raised inside a job's work at a checkpoint after Stop was clicked."""


@dataclass
class Job:
    """A background computation: ``work()`` (in a subclass) runs in a thread; progress is ``done`` of ``total``."""

    kind: str = "job"
    id: str = field(default_factory=lambda: uuid.uuid4().hex[:12])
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

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> Job:
        self.status = "running"
        self.started = time.time()
        self._thread = threading.Thread(target=self._run, name=f"bots-{self.kind}-{self.id}", daemon=True)
        self._thread.start()
        return self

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

    def request_stop(self) -> None:
        self._stop.set()

    @property
    def stop_requested(self) -> bool:
        return self._stop.is_set()

    def checkpoint(self) -> None:
        """Called by ``work`` between units of work: stop here if Stop was clicked."""
        if self._stop.is_set():
            raise StopRequested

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


_LOCK = threading.Lock()
_JOBS: dict[str, Job] = {}


def register(job: Job) -> Job:
    """Keep ``job`` on the server (dropping the oldest finished jobs beyond :data:`MAX_JOBS`) and start it."""
    with _LOCK:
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
