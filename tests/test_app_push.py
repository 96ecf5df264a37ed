"""A live box is redrawn when its job changes, pushed by the server (app/push.py), without a browser.

What the server does with a real Streamlit runtime - a rerun of the watching session's fragment -
is proved in Chromium (``tests/test_app_browser.py::test_a_runs_progress_and_end_are_pushed``);
here: which changes a job announces, the per-session throttle, the end pushed at once, watches
dropped, and the polling fallback where no push can reach a page (AppTest).
"""

from __future__ import annotations

import asyncio
import threading
import time

import pytest
from app_testing import finish_jobs, load_tiny, new_app

from app import jobs, push


class _Job(jobs.Job):
    kind = "toy"
    remote = False

    def work(self) -> None:
        pass


def _watch(session: str, last: float | None = None) -> push.Watch:
    w = push.Watch(session, f"frag-{session}", "page-hash", "run=abc")
    if last is not None:
        w.last_push = last
    return w


def test_without_a_streamlit_server_a_live_box_polls_every_two_seconds(monkeypatch, tmp_path):
    """AppTest has no real runtime: nothing can be pushed, so the fragments keep the browser's 2-second poll."""
    at = new_app(monkeypatch, tmp_path)
    load_tiny(at)
    at.button(key="btn.run").click().run()
    assert not at.exception, at.exception
    run = jobs.get(at.session_state["run"], "design")
    assert not push.available(run) and push.every(run) == push.POLL_EVERY_S
    push.watch(run)  # a no-op here: no watch is kept
    assert push.watching(run.id) == []
    finish_jobs(at)
    local = _Job()
    assert push.every(local) == push.POLL_EVERY_S and push.every(None) == push.POLL_EVERY_S


def test_a_job_in_a_worker_announces_its_start_its_progress_and_its_end(monkeypatch, tmp_path):
    """The listeners (app/push.py's among them) hear of every change of a design run, its end last and once."""
    heard: list[tuple[str, bool, str]] = []

    def listener(job: jobs.Job, ended: bool) -> None:
        heard.append((job.id, ended, job.status))

    jobs.on_change(listener)
    try:
        at = new_app(monkeypatch, tmp_path)
        load_tiny(at)
        at.button(key="btn.run").click().run()
        assert not at.exception, at.exception
        finish_jobs(at)
    finally:
        jobs._LISTENERS.pop(f"{listener.__module__}.{listener.__qualname__}")
    run = jobs.get(at.session_state["run"], "design")
    mine = [h for h in heard if h[0] == run.id]
    assert mine[-1] == (run.id, True, "finished")  # the end: last, with the job's final status
    assert [h for h in mine if h[1]] == [mine[-1]]  # ... and once
    assert len(mine) >= 3  # the start in a worker, at least one round sent back, the end
    assert all(status == "running" for _, ended, status in mine if not ended)


def test_the_queue_announces_a_waiting_jobs_new_place():
    heard: list[str] = []
    key = "test_app_push.queue_listener"
    jobs._LISTENERS[key] = lambda job, ended: heard.append(job.detail)
    try:
        queue = jobs.FairQueue(lambda: 1)
        first, second = _Job(), _Job()
        first.owner, second.owner = "ada", "bob"
        assert queue.acquire(first, poll_s=0.01)
        got: dict = {}
        t = threading.Thread(target=lambda: got.update(ok=queue.acquire(second, poll_s=0.01)), daemon=True)
        t.start()
        deadline = time.time() + 10
        while not heard and time.time() < deadline:
            time.sleep(0.005)
        assert heard and "0 job(s) ahead of it" in heard[0]
        n = len(heard)
        time.sleep(0.1)  # it polls every 0.01 s meanwhile: an unchanged place is not announced again
        assert len(heard) == n
        first.status, first.started = "finished", time.time() - 10
        queue.release(first)
        t.join(10)
        assert got == {"ok": True}
    finally:
        jobs._LISTENERS.pop(key)


def test_a_listener_that_fails_never_ends_the_job(caplog):
    key = "test_app_push.failing"
    jobs._LISTENERS[key] = lambda job, ended: 1 / 0
    try:
        jobs._changed(_Job(), ended=True)  # logged, not raised
    finally:
        jobs._LISTENERS.pop(key)
    assert "a listener of job" in caplog.text


def test_pushes_to_a_session_are_throttled_and_the_end_goes_at_once(monkeypatch):
    pushed: list[tuple[str, float]] = []
    monkeypatch.setattr(push, "PUSH_MIN_S", 0.2)
    monkeypatch.setattr(push, "_push", lambda w: (pushed.append((w.session_id, time.monotonic())),
                                                  setattr(w, "pending", None), setattr(w, "last_push", time.monotonic())))

    async def scenario() -> None:
        now = time.monotonic()
        fresh, stale = _watch("fresh", last=now), _watch("stale", last=now - 10)
        push._schedule("job", [fresh, stale], ended=False)
        assert [s for s, _ in pushed] == ["stale"]  # its last push was long ago: at once
        assert fresh.pending is not None  # drawn a moment ago: in PUSH_MIN_S
        push._schedule("job", [fresh, stale], ended=False)  # more changes meanwhile: one push still covers them
        assert [s for s, _ in pushed] == ["stale"] and stale.pending is not None
        await asyncio.sleep(0.35)
        assert sorted(s for s, _ in pushed) == ["fresh", "stale", "stale"]
        t_fresh = next(t for s, t in pushed if s == "fresh")
        assert t_fresh - now >= 0.19  # not before PUSH_MIN_S had passed since it was drawn
        push._schedule("job", [fresh], ended=False)
        assert fresh.pending is not None
        push._schedule("job", [fresh], ended=True)  # the end: the pending push cancelled, this one at once
        assert fresh.pending is None and [s for s, _ in pushed].count("fresh") == 2
        await asyncio.sleep(0.3)
        assert [s for s, _ in pushed].count("fresh") == 2  # the cancelled one never came

    asyncio.run(scenario())


def test_the_end_forgets_the_jobs_watches_and_a_gone_session_is_forgotten(monkeypatch):
    calls: list[tuple] = []

    class Loop:
        def call_soon_threadsafe(self, fn, *args):
            calls.append((fn, args))

    monkeypatch.setattr(push, "_event_loop", lambda: Loop())
    job = _Job()
    job.status = "running"
    with push._LOCK:
        push._WATCHES[job.id] = {"s1": _watch("s1"), "s2": _watch("s2")}
    push._job_changed(job, ended=False)
    assert calls[-1][0] is push._schedule and calls[-1][1][2] is False and push.watching(job.id) == ["s1", "s2"]
    push._job_changed(job, ended=True)
    assert calls[-1][1][2] is True and sorted(w.session_id for w in calls[-1][1][1]) == ["s1", "s2"]
    assert push.watching(job.id) == []  # nothing left to push for an ended job
    n = len(calls)
    push._job_changed(job, ended=False)
    assert len(calls) == n  # no watch: nothing handed to the loop

    with push._LOCK:
        push._WATCHES[job.id] = {"gone": _watch("gone")}

    class Runtime:
        def get_app_session(self, session_id):
            return None  # the browser has closed the tab

    monkeypatch.setattr(push, "_runtime", lambda: Runtime())
    push._push(push._WATCHES[job.id]["gone"])
    assert push.watching(job.id) == []


def test_a_push_asks_the_session_for_a_rerun_of_the_fragment_alone(monkeypatch):
    asked = []

    class Session:
        def request_rerun(self, client_state):
            asked.append(client_state)

    class Runtime:
        def get_app_session(self, session_id):
            return Session() if session_id == "s1" else None

    monkeypatch.setattr(push, "_runtime", lambda: Runtime())
    push._push(_watch("s1"))
    (cs,) = asked
    assert (cs.fragment_id, cs.page_script_hash, cs.query_string, cs.is_auto_rerun) == \
        ("frag-s1", "page-hash", "run=abc", True)
    assert not cs.HasField("widget_states")  # the session's widget values are left as they are


@pytest.mark.parametrize("raw, want", [("", push.SAFETY_EVERY_S), ("3600", 3600.0), ("1e9", 3600.0), ("0.5", 2.0),
                                       ("soon", push.SAFETY_EVERY_S)])
def test_the_browsers_safety_poll_can_be_set(monkeypatch, raw, want):
    monkeypatch.setattr(push, "available", lambda job: True)
    monkeypatch.setenv(push.SAFETY_ENV, raw)
    assert push.every(_Job()) == want


def test_apptests_stand_in_runtime_is_not_taken_for_a_server(monkeypatch):
    """AppTest installs ``MagicMock(spec=Runtime)``: neither the pushes nor the server's watchdog (abandoned work,
    memory housekeeping with ``gc.freeze``) may act on it."""
    from unittest.mock import MagicMock

    from streamlit.runtime import Runtime

    monkeypatch.setattr(Runtime, "_instance", MagicMock(spec=Runtime))
    assert isinstance(Runtime.instance(), Runtime)  # what an isinstance check would have let through
    assert jobs.streamlit_runtime() is None and push._runtime() is None and not push.available(_Job())


def test_a_box_registers_for_a_running_job_and_one_that_just_ended_gets_one_redraw(monkeypatch):
    """A box that drew its job running registers; if the job ended meanwhile, one redraw shows the end and nothing
    is registered - so a box that shows the end (and so calls nothing) is never asked to redraw again and again."""
    import types

    from streamlit.runtime import scriptrunner
    from streamlit.runtime.scriptrunner_utils import script_run_context

    calls: list[tuple] = []

    class Loop:
        def call_soon_threadsafe(self, fn, *args):
            calls.append((fn, args))

    ctx = types.SimpleNamespace(session_id="s1", page_script_hash="page", query_string="run=x")
    monkeypatch.setattr(push, "available", lambda job: True)
    monkeypatch.setattr(push, "_event_loop", lambda: Loop())
    monkeypatch.setattr(scriptrunner, "get_script_run_ctx", lambda *a, **k: ctx)
    monkeypatch.setattr(script_run_context.ThreadState, "get", staticmethod(lambda: types.SimpleNamespace(fragment_id="f1")))
    job = _Job()
    job.status = "running"
    push.watch(job)
    assert push.watching(job.id) == ["s1"] and calls == []
    push.watch(job)  # drawn again: still one watch
    assert push.watching(job.id) == ["s1"]
    with push._LOCK:
        push._WATCHES.pop(job.id)
    job.status = "finished"  # it ended (its end announced, say) before the box's next watch
    push.watch(job)
    assert push.watching(job.id) == []
    ((fn, (job_id, (w,), ended)),) = calls
    assert fn is push._schedule and job_id == job.id and ended and (w.session_id, w.fragment_id) == ("s1", "f1")
