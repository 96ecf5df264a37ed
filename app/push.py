"""A job's live box redrawn when the job changes, pushed by the server - not asked for by the browser every 2 s.

A page that follows a background job (the Design & simulate progress box, a ceiling's or an MRT size
curve's bar, the sidebar's line on the other pages) draws it in a Streamlit fragment. Polled, every
watching browser reruns that fragment every two seconds, and each rerun costs the browser about a
third of a CPU-second however little changed (Streamlit's frontend redraws the page's element tree):
with six people waiting for their runs, the browsers' polling outweighed the runs themselves
(``benchmarks/results/app_load.json``), and it grew with the wait.

Here the fragment registers, each time it is drawn, as a *watch* of its job: the session, the
fragment and the page it is on. When the job changes - its place in the queue, a finished round, its
end - the job's server thread calls :func:`_job_changed`, which asks each watching session to rerun
that fragment, exactly as the browser's own timer would (a rerun of the fragment alone, the
session's widget values as they are). A session is asked at most every :data:`PUSH_MIN_S` seconds (a
change in between is shown by the next one); the job's end is pushed at once, so a finished run's
results show without a poll's delay. The fragment still polls, every :data:`SAFETY_EVERY_S`, in case
a push is lost (a reconnecting browser).

Where the server cannot push - no Streamlit runtime in this process (``AppTest``), a Streamlit
version without the calls used here, or a job that runs in a server thread (a sweep) - the fragment
polls every :data:`POLL_EVERY_S` as before: :func:`every` says which.

The calls into the runtime (``Runtime.get_app_session``, ``AppSession.request_rerun`` on the
runtime's event loop) are Streamlit's own, the ones its file watcher uses to rerun a session; they
are not a public API, so every use is guarded and a failure falls back to polling.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from dataclasses import dataclass, field

from app import jobs, serverstate

POLL_EVERY_S = 2.0  # a live box's redraw interval where the server cannot push
SAFETY_EVERY_S = 20.0  # with pushes: the browser still asks this often (a missed push is shown by then)
SAFETY_ENV = "BOTS_LIVE_POLL_S"  # sets SAFETY_EVERY_S (seconds, 2 to 3600; a test that proves the pushes: 3600)
PUSH_MIN_S = 4.0  # at most one pushed redraw per session this often while the job goes on (its end: at once)

_LOG = logging.getLogger("bots.push")


@dataclass
class Watch:
    """One session's live box of one job: what a rerun of that fragment needs."""

    session_id: str
    fragment_id: str
    page_script_hash: str
    query_string: str
    last_push: float = field(default_factory=time.monotonic)  # of the last push, or of the box's drawing
    pending: object = None  # the event loop's handle of a push scheduled for later


_LOCK = serverstate.kept("push_lock", threading.Lock)
_WATCHES: dict[str, dict[str, Watch]] = serverstate.kept("push_watches", dict)  # job id -> session id -> watch


def _runtime():
    """Streamlit's runtime of a real server (None under AppTest, whose runtime is a stand-in, or without one)."""
    rt = jobs.streamlit_runtime()
    return rt if rt is not None and hasattr(rt, "get_app_session") else None


def available(job: jobs.Job | None) -> bool:
    """Whether the server pushes ``job``'s changes to the pages (a real server, a job in a worker process)."""
    return job is not None and job.remote and _runtime() is not None and _event_loop() is not None


def every(job: jobs.Job | None) -> float:
    """The redraw interval a live box of ``job`` should poll at: :data:`SAFETY_EVERY_S` (or ``$BOTS_LIVE_POLL_S``)
    where pushes reach it, else :data:`POLL_EVERY_S`."""
    if not available(job):
        return POLL_EVERY_S
    raw = os.environ.get(SAFETY_ENV, "").strip()
    try:
        return min(3600.0, max(POLL_EVERY_S, float(raw))) if raw else SAFETY_EVERY_S
    except ValueError:
        _LOG.warning("$%s=%r is not a number of seconds (2 to 3600): %s s used", SAFETY_ENV, raw, SAFETY_EVERY_S)
        return SAFETY_EVERY_S


def _event_loop():
    rt = _runtime()
    if rt is None:
        return None
    try:
        return rt._get_async_objs().eventloop  # the loop the runtime's sessions live on
    except Exception:  # noqa: BLE001 - not started, or another Streamlit version
        return None


def watch(job: jobs.Job | None) -> None:
    """Called inside a live box's fragment that shows ``job`` running: redraw this fragment when ``job`` changes.

    Call it only for a job the box draws as running: a box that shows a job's end must not ask to be redrawn
    at that end, or each redraw would ask for the next. A job that has ended since the box read it gets one
    redraw, which shows the end.
    """
    if not available(job):
        return
    try:
        from streamlit.runtime.scriptrunner import get_script_run_ctx
        from streamlit.runtime.scriptrunner_utils.script_run_context import ThreadState

        ctx = get_script_run_ctx()
        fragment_id = ThreadState.get().fragment_id
        if ctx is None or not fragment_id:
            return
        w = Watch(ctx.session_id, fragment_id, ctx.page_script_hash, ctx.query_string)
    except Exception:  # noqa: BLE001 - another Streamlit version: the fragment polls
        _LOG.debug("no push for job %s", getattr(job, "id", "?"), exc_info=True)
        return
    assert job is not None
    with _LOCK:
        ended = not job.running  # (its status is final before its end is announced)
        if not ended:
            mine = _WATCHES.setdefault(job.id, {})
            old = mine.get(w.session_id)
            if old is not None and old.fragment_id == w.fragment_id:  # drawn again: the next push PUSH_MIN_S from now
                old.page_script_hash, old.query_string, old.last_push = w.page_script_hash, w.query_string, w.last_push
            else:
                mine[w.session_id] = w
    if ended:  # it ended between the box's read and now, perhaps before this watch could hear of it: one redraw
        loop = _event_loop()
        if loop is not None:
            try:
                loop.call_soon_threadsafe(_schedule, job.id, [w], True)
            except RuntimeError:  # the loop has closed: the server is stopping
                pass


def watching(job_id: str) -> list[str]:
    """The sessions watching job ``job_id`` (tests, diagnosis)."""
    with _LOCK:
        return sorted(_WATCHES.get(job_id, {}))


def _job_changed(job: jobs.Job, ended: bool) -> None:
    """In the job's server thread (or the queue's): push a redraw to every session watching ``job``."""
    loop = _event_loop()
    with _LOCK:
        mine = list(_WATCHES.get(job.id, {}).values())
        if ended:
            _WATCHES.pop(job.id, None)
    if loop is None or not mine:
        return
    try:
        loop.call_soon_threadsafe(_schedule, job.id, mine, ended)
    except RuntimeError:  # the loop has closed: the server is stopping
        pass


def _schedule(job_id: str, mine: list[Watch], ended: bool) -> None:
    """On the runtime's event loop: each watch's push, now or once :data:`PUSH_MIN_S` has passed since its last."""
    import asyncio

    loop = asyncio.get_running_loop()
    now = time.monotonic()
    for w in mine:
        wait = 0.0 if ended else max(0.0, w.last_push + PUSH_MIN_S - now)
        if w.pending is not None:
            if not ended:
                continue  # a push is already due: it will show this change too
            w.pending.cancel()
            w.pending = None
        if wait <= 0:
            _push(w)
        else:
            w.pending = loop.call_later(wait, _push, w)


def _push(w: Watch) -> None:
    """On the runtime's event loop: ask session ``w.session_id`` to rerun the fragment ``w.fragment_id``."""
    w.pending, w.last_push = None, time.monotonic()
    rt = _runtime()
    try:
        session = None if rt is None else rt.get_app_session(w.session_id)
        if session is None:  # the browser has gone: nothing to redraw
            _forget(w.session_id)
            return
        from streamlit.proto.ClientState_pb2 import ClientState

        # as the browser's own timer asks for it: the fragment alone, on the page it is on; no widget values are
        # sent, so the session's stay as they are. A fragment the page no longer has is refused by the session.
        cs = ClientState(query_string=w.query_string, page_script_hash=w.page_script_hash, fragment_id=w.fragment_id,
                         is_auto_rerun=True)
        session.request_rerun(cs)
    except Exception:  # noqa: BLE001 - a push is a courtesy: the fragment's own poll shows the change
        _LOG.warning("could not push a redraw to session %s", w.session_id[:8], exc_info=True)


def _forget(session_id: str) -> None:
    with _LOCK:
        for mine in _WATCHES.values():
            mine.pop(session_id, None)
        for job_id in [k for k, v in _WATCHES.items() if not v]:
            del _WATCHES[job_id]


jobs.on_change(_job_changed)
