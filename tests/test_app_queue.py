"""The server's fair queue for worker slots and the stopping of abandoned work (app.jobs), without a browser."""

from __future__ import annotations

import threading
import time

from app import jobs


class _Job(jobs.Job):
    kind = "toy"
    remote = False

    def work(self) -> None:
        pass


def _waiting(queue: jobs.FairQueue, owner: str) -> _Job:
    j = _Job()
    j.owner = owner
    t = threading.Thread(target=lambda: j.__dict__.__setitem__("got", queue.acquire(j, poll_s=0.01)), daemon=True)
    t.start()
    deadline = time.time() + 10
    while j not in queue.waiting and j not in queue.running and time.time() < deadline:
        time.sleep(0.005)
    j._waiter = t  # type: ignore[attr-defined]
    return j


def _started(j: _Job, timeout: float = 10) -> bool:
    j._waiter.join(timeout)  # type: ignore[attr-defined]
    return bool(j.__dict__.get("got"))


def test_one_person_many_jobs_does_not_hold_the_others_back():
    queue = jobs.FairQueue(lambda: 1)
    a1 = _waiting(queue, "ada")
    assert _started(a1)
    a2, a3 = _waiting(queue, "ada"), _waiting(queue, "ada")
    b1 = _waiting(queue, "bob")  # Bob asks last, but Ada has been served and Bob not
    assert queue.order() == [b1, a2, a3]
    text = queue.describe(a3)
    assert "2 job(s) ahead of it" in text and "1 worker process(es) busy" in text and "about" not in text  # no history
    a1.status, a1.started = "finished", time.time() - 30
    queue.release(a1)  # a finished toy job took 30 s here: the estimate uses it
    assert _started(b1) and queue.order() == [a2, a3]
    # a3 waits for the running job and the one ahead of it: two jobs of about 30 s on the one worker
    assert "1 job(s) ahead of it" in queue.describe(a3) and "about 60 s until it starts" in queue.describe(a3)
    b1.status = "finished"
    queue.release(b1)
    assert _started(a2) and not a3._waiter.join(0.05) and a3 in queue.waiting  # type: ignore[attr-defined]
    a3.request_stop()  # stopped while waiting: leaves the queue, never runs
    assert not _started(a3) and a3 not in queue.waiting and queue.running == [a2]


def test_capacity_is_the_number_of_workers():
    queue = jobs.FairQueue(lambda: 2)
    a, b = _waiting(queue, "ada"), _waiting(queue, "ada")
    assert _started(a) and _started(b)
    c = _waiting(queue, "bob")
    assert c in queue.waiting and len(queue.running) == 2
    a.status = "stopped"
    queue.release(a)
    assert _started(c) and queue.durations == {}  # only finished jobs teach the estimate


def test_work_whose_every_tab_closed_is_stopped_after_the_grace(monkeypatch):
    job = _Job()
    job.status = "running"
    other = _Job()
    other.status = "running"  # started outside a page: no follower, never stopped
    monkeypatch.setattr(jobs, "all_jobs", lambda: [job, other])
    jobs.followed_by(job, "tab-1")
    jobs.followed_by(job, "tab-2")
    connected = {"tab-2"}
    assert jobs.stop_abandoned(connected.__contains__, now=0) == []
    connected.clear()  # both tabs closed
    assert jobs.stop_abandoned(connected.__contains__, now=10) == []  # the clock starts
    assert jobs.stop_abandoned(connected.__contains__, now=10 + jobs.ABANDONED_AFTER_S - 1) == []
    connected.add("tab-1")  # a reconnect within the grace resets it
    assert jobs.stop_abandoned(connected.__contains__, now=100) == []
    connected.clear()
    assert jobs.stop_abandoned(connected.__contains__, now=200) == []
    assert jobs.stop_abandoned(connected.__contains__, now=200 + jobs.ABANDONED_AFTER_S) == [job]
    assert job.stop_requested and "no browser session followed it" in job.stop_reason
    assert not other.stop_requested


def test_a_reimported_module_finds_the_servers_jobs_queue_and_pool():
    """Streamlit re-imports a changed app module: the registry, the queue and the worker pool must survive it."""
    import importlib

    from app import workers

    job = _Job()
    jobs._JOBS[job.id] = job
    queue, pool = jobs.QUEUE, workers._POOL
    try:
        importlib.reload(jobs)
        importlib.reload(workers)
        assert jobs.get(job.id) is job and jobs.QUEUE is queue and workers._POOL is pool
    finally:
        jobs._JOBS.pop(job.id, None)
