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

**Fair queue.** A job in a worker first waits for a free worker in :data:`QUEUE`, a queue shared
by every session of the server: when a worker frees, the next job is the waiting one of the owner
with the fewest jobs running, the owner served longest ago first - so one person's four jobs do
not hold the others back. While it waits, its ``detail`` says its place and an estimate from the
jobs of its kind that finished here. **Abandoned work** is stopped: a job no browser session has
followed for :data:`ABANDONED_AFTER_S` (every tab closed; the Streamlit runtime says which
sessions are connected) is asked to stop, and a waiting one leaves the queue.

No streamlit import here: the registry lives in this module, imported once per server process.
"""

from __future__ import annotations

import atexit
import ctypes
import functools
import gc
import logging
import os
import pickle
import shutil
import tempfile
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

from app import serverstate
from bots_engine.storage import StoreError

KEEP_IN_MEMORY = 12  # finished jobs held in the server's memory; the least recently read beyond these go to disk
MAX_KEPT_PER_OWNER = 32  # finished jobs kept per session or signed-in person (memory and disk): the oldest go first
MAX_JOBS = 256  # finished jobs kept per server process, all owners together (memory and disk)
KEEP_FINISHED_S = 6 * 3600  # a finished job (and its results) is dropped this long after it ended
MAX_RUNNING_PER_SESSION = 4  # jobs one browser session (or one signed-in person) may have running at once
ABANDONED_AFTER_S = 60.0  # a job no connected browser session follows for this long is stopped


class TooManyJobs(Exception):
    """A session asked for more running jobs than :data:`MAX_RUNNING_PER_SESSION`; the message says what to do."""
POLL_S = 0.5  # how often the server reads what a job in a worker has sent (its end: at once)
PUBLISH_EVERY_S = 0.25  # a job in a worker sends its progress at most this often (new results at once)


class StopRequested(Exception):
    """Raised inside a job's work at a checkpoint after Stop was clicked."""


@dataclass
class Job:
    """A background computation: ``work()`` (in a subclass) runs in a thread; progress is ``done`` of ``total``."""

    remote: ClassVar[bool] = True  # work() runs in a worker process (app.workers), not in the server
    published: ClassVar[tuple[str, ...]] = ()  # fields work() sets that the server's copy receives
    transient: ClassVar[tuple[str, ...]] = ()  # fields left out when a finished job goes to disk (None, or emptied)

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
        self.followers: set[str] = set()  # the Streamlit sessions that show this job (server side only)
        self.unfollowed_since: float | None = None
        self.queued_at: float | None = None  # when it began waiting for a worker (None: not waiting)
        self.stop_reason = ""  # why the server stopped it (abandoned), when it did
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._remote_stop = None  # the Dask event a job in a worker checks
        self._channel = None  # in the worker: (queue, stop event)
        self._sent: dict = {}
        self._last_publish = 0.0

    def __getstate__(self) -> dict:  # what is sent to a worker: the fields, not the server's thread and locks
        state = dict(self.__dict__)
        for k in ("_stop", "_thread", "_remote_stop", "_channel", "followers", "unfollowed_since"):
            state.pop(k, None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._stop, self._thread, self._remote_stop, self._channel = threading.Event(), None, None, None
        self.followers, self.unfollowed_since = set(), None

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
        from dask.distributed import Event, Queue, wait

        from app import workers

        slot = False
        try:
            if not QUEUE.acquire(self):  # stopped (or abandoned) while it waited: nothing ran
                self.status, self.message = "stopped", self.stop_reason
                self.detail = "stopped before a worker was free"
                return
            slot = True
            c = workers.client()
            queue = Queue(f"bots-job-{self.id}", client=c)
            self._remote_stop = Event(f"bots-stop-{self.id}", client=c)
            if self._stop.is_set():
                self._remote_stop.set()
            future = c.submit(_work_in_worker, self, pure=False, key=f"bots-{self.kind}-{self.id}")
            self.detail = "starting in a worker process"
            _changed(self)
            while True:  # a non-blocking read (a blocking one logs a traceback in the scheduler on its timeout)
                finished = future.done()
                items = queue.get(batch=True)
                for item in items:
                    self._apply(item)
                if items and not finished:
                    _changed(self)
                if finished:
                    break
                try:  # the end is seen at once; what it sends meanwhile, every POLL_S
                    wait([future], timeout=POLL_S)
                except TimeoutError:
                    pass
            self.status, self.message = future.result()
            self.message = self.message or self.stop_reason
            self.on_server_finish()
            queue.close()  # the scheduler forgets the queue and the event once both ends let go
            self._remote_stop.clear()
        except Exception as exc:  # the cluster itself failed (a worker died, it could not start)
            self.status, self.message = "failed", one_line(exc)
        finally:
            self.finished_at = time.time()
            if slot:
                QUEUE.release(self)
            _ended(self)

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
            _ended(self)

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
    job.__dict__.clear()  # its results have been sent: the worker keeps nothing of them
    release_memory(freeze=not _IN_WORKER["frozen"])  # (the first job: the loaded engine is left out from then on)
    _IN_WORKER["frozen"] = True
    return status, message


_IN_WORKER = {"frozen": False}


class FairQueue:
    """The server's waiting room for worker slots, shared fairly between owners (see the module docstring)."""

    def __init__(self, capacity: Callable[[], int]):
        self._capacity = capacity
        self._cond = threading.Condition()
        self.waiting: list[Job] = []
        self.running: list[Job] = []
        self._served: dict[str, float] = {}  # owner -> when a job of theirs last got a worker
        self.durations: dict[str, list[float]] = {}  # kind -> seconds the finished jobs of that kind ran here

    def order(self) -> list[Job]:
        """The waiting jobs in the order they will get a worker (as things stand now)."""
        with self._cond:
            waiting, busy, served = list(self.waiting), {}, dict(self._served)
            for j in self.running:
                busy[j.owner] = busy.get(j.owner, 0) + 1
        out = []
        while waiting:
            nxt = min(waiting, key=lambda j: (busy.get(j.owner, 0), served.get(j.owner, float("-inf")), j.queued_at))
            waiting.remove(nxt)
            out.append(nxt)
            busy[nxt.owner] = busy.get(nxt.owner, 0) + 1
            served[nxt.owner] = 1e18 + len(out)  # just served: behind every owner not served in this plan
        return out

    def typical_seconds(self, kind: str) -> float | None:
        done = sorted(self.durations.get(kind, []))
        return done[len(done) // 2] if done else None

    def describe(self, job: Job) -> str:
        """Where ``job`` waits, in words: its place, the workers, and an estimate when jobs of its kind ran here."""
        order = self.order()
        ahead = order.index(job) if job in order else 0
        cap = max(1, self._capacity())
        typical = self.typical_seconds(job.kind)
        wait = "" if typical is None else f"; about {format_duration((ahead // cap + 1) * typical)} until it starts"
        return (f"waiting for a worker: {ahead} job(s) ahead of it, all {cap} worker process(es) busy{wait} "
                f"(the queue is shared fairly between everyone using this server)")

    def acquire(self, job: Job, poll_s: float = 0.5) -> bool:
        """Wait for a worker for ``job``; False when it was stopped first (it then leaves the queue)."""
        with self._cond:
            job.queued_at = time.time()
            self.waiting.append(job)
        try:
            while True:
                with self._cond:
                    if job._stop.is_set():
                        return False
                    if len(self.running) < max(1, self._capacity()) and self.order()[:1] == [job]:
                        self.waiting.remove(job)
                        self.running.append(job)
                        self._served[job.owner] = time.time()
                        self._cond.notify_all()
                        job.queued_at = None
                        return True
                    detail = self.describe(job)
                    if detail != job.detail:
                        job.detail = detail
                        _changed(job)
                    self._cond.wait(poll_s)
        finally:
            with self._cond:
                if job in self.waiting:
                    self.waiting.remove(job)
                job.queued_at = None
                self._cond.notify_all()

    def release(self, job: Job) -> None:
        with self._cond:
            if job in self.running:
                self.running.remove(job)
                if job.status == "finished":
                    self.durations.setdefault(job.kind, []).append(job.elapsed)
                    del self.durations[job.kind][:-50]
            self._cond.notify_all()


def _worker_slots() -> int:
    from app import workers

    try:
        return workers.worker_count()
    except workers.WorkerError:
        return 1


QUEUE: FairQueue = serverstate.kept("queue", lambda: FairQueue(_worker_slots))


_LISTENERS: dict[str, Callable[[Job, bool], None]] = serverstate.kept("job_listeners", dict)


def on_change(fn: Callable[[Job, bool], None]) -> None:
    """Call ``fn(job, ended)`` whenever a job in a worker changes: its place in the queue, what its work sent, its end.

    ``fn`` is called in the job's server thread and must return at once (``app/push.py`` hands it to the web
    server's event loop); registering the same function again (a re-imported module) replaces it.
    """
    _LISTENERS[f"{fn.__module__}.{fn.__qualname__}"] = fn


def _changed(job: Job, ended: bool = False) -> None:
    for fn in list(_LISTENERS.values()):
        try:
            fn(job, ended)
        except Exception:  # noqa: BLE001 - a listener's failure never ends a job
            logging.getLogger("bots.jobs").exception("a listener of job %s failed", job.id)


def followed_by(job: Job, session: str | None) -> None:
    """Note that the Streamlit session ``session`` shows ``job`` (for :func:`stop_abandoned`)."""
    if session:
        job.followers.add(session)


def stop_abandoned(is_active: Callable[[str], bool], now: float | None = None) -> list[Job]:
    """Stop the running jobs whose every follower session has been gone for :data:`ABANDONED_AFTER_S`; those stopped.

    ``is_active(session_id)``: whether a Streamlit session is connected now (``Runtime.is_active_session``).
    A job no session ever followed (started outside a page) is left alone.
    """
    now = time.time() if now is None else now
    stopped = []
    for job in all_jobs():
        if not job.running or not job.followers or job._stop.is_set():  # (a stop asked for: it ends at a checkpoint)
            continue
        if any(is_active(s) for s in list(job.followers)):
            job.unfollowed_since = None
            continue
        if job.unfollowed_since is None:
            job.unfollowed_since = now
        elif now - job.unfollowed_since >= ABANDONED_AFTER_S:
            job.stop_reason = (f"stopped: no browser session followed it for {ABANDONED_AFTER_S:.0f} s (every tab "
                               "that showed it was closed)")
            job.request_stop()
            stopped.append(job)
            logging.getLogger("bots.jobs").warning("stopped %s job %s of %s: no connected browser session followed it "
                                                   "for %.0f s", job.kind, job.id, job.owner[:40], ABANDONED_AFTER_S)
    return stopped


RELEASE_MEMORY_EVERY_S = 10.0  # how often the server collects its garbage and hands freed memory back


def release_memory(freeze: bool = False) -> None:
    """Collect the server's cyclic garbage and give freed heap pages back to the system (glibc's ``malloc_trim``).

    Streamlit's own collection after every script run is off (``runner.postScriptGC``: most of the
    server's CPU with six sessions); this runs instead, every :data:`RELEASE_MEMORY_EVERY_S` (a page's
    plotly figures are cycles: only a collection frees them). Without the trim, the pages freed by the
    sessions' script threads stay with the process. ``freeze`` (the watchdog's first call, once the
    app's modules are loaded): what is alive now - the imported libraries, some 340,000 objects - is
    left out of every later collection, which then takes milliseconds instead of 0.15 s.
    """
    gc.collect()
    if freeze:
        gc.freeze()
    trim = _malloc_trim()
    if trim is not None:
        trim(0)


@functools.lru_cache(maxsize=1)
def _malloc_trim():
    try:
        return ctypes.CDLL("libc.so.6").malloc_trim
    except (OSError, AttributeError):  # not glibc (macOS, musl): the collection alone
        return None


TRACE_MEMORY_ENV = "BOTS_TRACE_MEMORY"  # a file: the watchdog traces the server's allocations and reports there
TRACE_MEMORY_EVERY_S = 120.0


class _MemoryTrace:
    """A diagnosis for an operator (``$BOTS_TRACE_MEMORY=FILE``): what the server's memory grew by, and where.

    Python's ``tracemalloc`` follows every allocation (it slows the server down; never on by default).
    After :data:`TRACE_MEMORY_EVERY_S` it takes a first snapshot; every :data:`TRACE_MEMORY_EVERY_S`
    after it, the file gets the traced total and the 12 call sites that grew most since that snapshot,
    after a collection (so what is left is held, not garbage).
    """

    def __init__(self, path: str):
        import tracemalloc

        self.path, self.tracemalloc = Path(path), tracemalloc
        tracemalloc.start(12)
        self.first = None
        self.last = time.monotonic()

    def step(self) -> None:
        if time.monotonic() - self.last < TRACE_MEMORY_EVERY_S:  # (the first snapshot too: after the warm-up)
            return
        self.last = time.monotonic()
        gc.collect()
        snap = self.tracemalloc.take_snapshot().filter_traces([self.tracemalloc.Filter(False, self.tracemalloc.__file__)])
        if self.first is None:
            self.first = snap
            return
        lines = [f"--- {time.strftime('%H:%M:%S')} traced {self.tracemalloc.get_traced_memory()[0] / 1e6:,.1f} MB"]
        for d in snap.compare_to(self.first, "traceback")[:12]:
            lines.append(f"{d.size_diff / 1e6:+,.2f} MB ({d.count_diff:+,} blocks), now {d.size / 1e6:,.2f} MB")
            lines += [f"    {f.filename}:{f.lineno}" for f in d.traceback[-6:]]
        with self.path.open("a", encoding="utf-8") as out:
            out.write("\n".join(lines) + "\n")


def streamlit_runtime():
    """The Streamlit runtime of a real server in this process; None in a test's process - AppTest installs a
    ``MagicMock(spec=Runtime)``, which passes an ``isinstance`` check - or where none runs."""
    from streamlit import runtime

    if not runtime.exists():
        return None
    rt = runtime.get_instance()
    return rt if type(rt) is runtime.Runtime else None


def _watch_abandoned(every_s: float = 5.0) -> None:
    """A server thread: every few seconds, :func:`stop_abandoned` with the Streamlit runtime's connected sessions;
    every :data:`RELEASE_MEMORY_EVERY_S`, :func:`release_memory`."""
    released, frozen = time.monotonic(), False
    trace = _MemoryTrace(os.environ[TRACE_MEMORY_ENV]) if os.environ.get(TRACE_MEMORY_ENV) else None
    while True:
        time.sleep(every_s)
        try:
            rt = streamlit_runtime()
            if rt is None:
                continue  # (not a server: a test's process is neither watched nor frozen)
            stop_abandoned(rt.is_active_session)
            if time.monotonic() - released >= RELEASE_MEMORY_EVERY_S:
                release_memory(freeze=not frozen)
                released, frozen = time.monotonic(), True
            if trace is not None:
                trace.step()
        except Exception:  # noqa: BLE001 - a watchdog never takes the server down
            pass


_WATCHER: list[threading.Thread] = serverstate.kept("watcher", list)


def start_watchdog() -> None:
    """Start the abandoned-work watchdog once per server process (called by the app's first page run)."""
    with _LOCK:
        if not _WATCHER:
            t = threading.Thread(target=_watch_abandoned, name="bots-abandoned-jobs", daemon=True)
            t.start()
            _WATCHER.append(t)


_LOCK = serverstate.kept("jobs_lock", threading.Lock)
_JOBS: dict[str, Job] = serverstate.kept("jobs", dict)  # kept across a re-import of this module (app.serverstate)
_ON_DISK: dict[str, JobInfo] = serverstate.kept("jobs_on_disk", dict)  # finished jobs moved to disk, by id
_READ: dict[str, float] = serverstate.kept("jobs_read", dict)  # job id -> when a page last read it


@dataclass(frozen=True)
class JobInfo:
    """What the workspace lists of a kept job without loading its results: a job in memory or on disk."""

    id: str
    kind: str
    owner: str
    status: str
    done: int
    total: int
    started: float
    finished_at: float | None

    @classmethod
    def of(cls, job: Job) -> JobInfo:
        return cls(job.id, job.kind, job.owner, job.status, job.done, job.total, job.started, job.finished_at)


def _spill_dir() -> Path:
    """This server process's own folder for finished jobs (made by ``mkdtemp``: readable by this user only).

    A job is pickled there by this process and read back only by it; the folder goes when the
    process ends - as the jobs in memory do (a restarted server has no jobs).
    """
    folder = serverstate.kept("jobs_dir", _make_spill_dir)
    return Path(folder)


def _make_spill_dir() -> str:
    folder = tempfile.mkdtemp(prefix="bots-finished-jobs-")
    atexit.register(shutil.rmtree, folder, True)
    return folder


def _to_disk(job: Job) -> None:
    """Move a finished job from memory to disk (called with ``_LOCK`` held); one that cannot be pickled is dropped,
    one a page is changing just now stays in memory until the next time the limits apply."""
    state = job.__getstate__()
    for name in job.transient:  # (a dict or list: emptied)
        value = state.get(name)
        state[name] = type(value)() if isinstance(value, (dict, list)) else None
    try:
        data = pickle.dumps((type(job), state), protocol=pickle.HIGHEST_PROTOCOL)
    except RuntimeError:  # a page changed it meanwhile (a dict grew while it was pickled): kept, tried next time
        return
    except Exception as exc:  # noqa: BLE001 - it cannot be pickled: memory stays bounded, the job goes, the log says why
        _JOBS.pop(job.id, None)
        logging.getLogger("bots.jobs").warning("dropped finished %s job %s (could not keep it on disk: %s)", job.kind,
                                               job.id, one_line(exc))
        return
    _JOBS.pop(job.id, None)
    try:
        path = _spill_dir() / f"{job.id}.pickle"
        tmp = path.with_suffix(".tmp")
        tmp.write_bytes(data)
        os.replace(tmp, path)
    except OSError as exc:  # a full disk: memory stays bounded, the job goes, the log says why
        logging.getLogger("bots.jobs").warning("dropped finished %s job %s (could not write it to disk: %s)", job.kind,
                                               job.id, one_line(exc))
        return
    _ON_DISK[job.id] = JobInfo.of(job)


def _from_disk(job_id: str) -> Job | None:
    """Load a finished job back into memory (called with ``_LOCK`` held); None when its file has gone."""
    info = _ON_DISK.pop(job_id, None)
    if info is None:
        return None
    path = _spill_dir() / f"{job_id}.pickle"
    try:
        cls, state = pickle.loads(path.read_bytes())  # written by this process, in its private folder
        path.unlink(missing_ok=True)
    except Exception as exc:  # noqa: BLE001 - a file removed or damaged under the server: the job is gone
        logging.getLogger("bots.jobs").warning("finished %s job %s could not be read back: %s", info.kind, job_id,
                                               one_line(exc))
        return None
    job = cls.__new__(cls)
    job.__setstate__(state)
    _JOBS[job.id] = job
    return job


def _forget(job_id: str) -> None:
    _JOBS.pop(job_id, None)
    _READ.pop(job_id, None)
    if _ON_DISK.pop(job_id, None) is not None:
        (_spill_dir() / f"{job_id}.pickle").unlink(missing_ok=True)


def _trim(now: float, keep: str | None = None) -> None:
    """Apply the limits (called with ``_LOCK`` held); ``keep``: the id just read, which stays in memory.

    Dropped: finished jobs older than :data:`KEEP_FINISHED_S`, an owner's oldest finished ones beyond
    :data:`MAX_KEPT_PER_OWNER`, the server's oldest beyond :data:`MAX_JOBS`. Then :func:`_spill_over`.
    """
    finished = [JobInfo.of(j) for j in _JOBS.values() if not j.running and j.finished_at is not None]
    finished += list(_ON_DISK.values())
    finished.sort(key=lambda j: j.started)
    for j in finished:
        if now - (j.finished_at or now) > KEEP_FINISHED_S:
            _forget(j.id)
    finished = [j for j in finished if j.id in _JOBS or j.id in _ON_DISK]
    per_owner: dict[str, list[JobInfo]] = {}
    for j in finished:
        per_owner.setdefault(j.owner, []).append(j)
    for mine in per_owner.values():
        for j in mine[: max(0, len(mine) - MAX_KEPT_PER_OWNER)]:
            _forget(j.id)
    finished = [j for j in finished if j.id in _JOBS or j.id in _ON_DISK]
    for j in finished[: max(0, len(finished) - MAX_JOBS)]:
        _forget(j.id)
    _spill_over(keep)


def _spill_over(keep: str | None = None) -> None:
    """The finished jobs in memory beyond :data:`KEEP_IN_MEMORY` go to disk, the least recently read first (called
    with ``_LOCK`` held; ``keep`` stays)."""
    in_memory = [j for j in _JOBS.values() if not j.running and j.finished_at is not None]
    if len(in_memory) <= KEEP_IN_MEMORY:
        return
    in_memory.sort(key=lambda j: (j.id == keep, _READ.get(j.id, j.finished_at or 0.0)))  # ``keep`` last
    for j in in_memory[: len(in_memory) - KEEP_IN_MEMORY]:
        _to_disk(j)


def _ended(job: Job) -> None:
    """A job has just ended (in its server thread): the pages showing it are told, and the limits apply again, the
    job itself staying in memory."""
    _changed(job, ended=True)
    try:
        with _LOCK:
            if job.id in _JOBS:
                _READ[job.id] = time.time()
                _trim(time.time(), keep=job.id)
    except Exception:  # noqa: BLE001 - the limits are applied again at the next job; the job's end is what matters
        logging.getLogger("bots.jobs").exception("applying the job limits after %s failed", job.id)


def register(job: Job) -> Job:
    """Keep ``job`` on the server and start it.

    Memory stays bounded over hours of use: at most :data:`KEEP_IN_MEMORY` finished jobs are held
    in memory (the others wait on disk, read back when a page asks for them); finished jobs are
    dropped :data:`KEEP_FINISHED_S` after they ended, and the oldest beyond :data:`MAX_KEPT_PER_OWNER`
    per owner and :data:`MAX_JOBS` in all. A session (``job.owner``) may have at most
    :data:`MAX_RUNNING_PER_SESSION` jobs running: one more is :class:`TooManyJobs`.
    """
    now = time.time()
    with _LOCK:
        if job.owner:
            mine = [j for j in _JOBS.values() if j.running and j.owner == job.owner]
            if len(mine) >= MAX_RUNNING_PER_SESSION:
                raise TooManyJobs(f"{len(mine)} of your jobs are running ({', '.join(sorted(j.kind for j in mine))}), "
                                  f"the most one session may have at once; stop one or wait for one to finish")
        _JOBS[job.id] = job
        _READ[job.id] = now
        _trim(now)
    return job.start()


def get(job_id: str | None, kind: str | None = None) -> Job | None:
    """The job with this id (and kind), or None when this server has none (never started, dropped, or restarted since).

    A finished job that went to disk is read back (and another, the least recently read, takes its place there).
    """
    if not job_id:
        return None
    job_id = str(job_id)
    with _LOCK:
        job = _JOBS.get(job_id)
        if job is None and job_id in _ON_DISK and (kind is None or _ON_DISK[job_id].kind == kind):
            job = _from_disk(job_id)
        if job is not None:
            _READ[job_id] = time.time()
            if job.finished_at is not None:  # (on every page run: only the memory limit, a count when nothing is over)
                _spill_over(keep=job_id)
    return job if job is not None and (kind is None or job.kind == kind) else None


def all_jobs() -> list[Job]:
    """The jobs in memory: every running one, and the finished ones read lately (:func:`kept` lists them all)."""
    with _LOCK:
        return list(_JOBS.values())


def kept(owner: str | None = None) -> list[JobInfo]:
    """Every job this server keeps (in memory or on disk), of ``owner`` when given, the newest first."""
    with _LOCK:
        infos = [JobInfo.of(j) for j in _JOBS.values()] + list(_ON_DISK.values())
    return sorted((j for j in infos if owner is None or j.owner == owner), key=lambda j: -j.started)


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
