"""Jobs of one dashboard server cannot change each other's numbers (issue: "Close the server ... to cross-talk").

Several AppTest sessions share one server process (the job registry, the worker pool): four design
runs with different seeds, a comparison and a real study's proposal are started one right after
the other, so they run at the same time; each result must be bit-identical to the same work done
alone, and the result cache must hold only such results. The reference values are computed alone
in this test process, before any job starts.
"""

from __future__ import annotations

import io
import re
import shutil
from contextlib import redirect_stdout
from dataclasses import dataclass, field

import numpy as np
from app_testing import TINY_PRESET, finish_jobs, load_tiny, new_app, texts, tiny_config

from app.jobs import Job
from bots_engine.cli import main as bots
from bots_engine.simulation import run_study
from bots_engine.simulation.cache import load_cached_summary
from bots_engine.storage import create_study

SEEDS = [11, 12, 13, 14]


def _design_session(monkeypatch, tmp_path, seed: int):
    at = new_app(monkeypatch, tmp_path)
    load_tiny(at)
    at.number_input(key="cfg.seed").set_value(seed).run()
    assert not at.exception, at.exception
    return at


def test_concurrent_jobs_give_the_numbers_they_give_alone(monkeypatch, tmp_path):
    from app import jobs

    base = tiny_config()
    # --- alone, in this process, one after the other
    alone = {seed: run_study(base.with_overrides(seed=seed), 0) for seed in SEEDS}
    study = tmp_path / "studies" / "pilot.db"
    study.parent.mkdir(parents=True)
    create_study(base, study)
    with redirect_stdout(io.StringIO()):  # the MRT and the Sobol round rehearsed: round 2 is a BO proposal
        for _ in range(2):
            assert bots(["study", "next", "--db", str(study), "--out", str(tmp_path / "warmup")]) == 0
            assert bots(["study", "simulate-round", "--db", str(study)]) == 0
    solo = tmp_path / "solo.db"
    shutil.copyfile(study, solo)
    with redirect_stdout(io.StringIO()):
        assert bots(["study", "next", "--db", str(solo), "--out", str(tmp_path / "solo-next")]) == 0
    solo_files = {p.name: p.read_bytes() for p in (tmp_path / "solo-next").iterdir()}

    # --- at once, from six sessions of one server
    sessions = [_design_session(monkeypatch, tmp_path, seed) for seed in SEEDS]
    cmp = new_app(monkeypatch, tmp_path, page="views/compare.py")
    cmp.multiselect(key="cmp.presets").set_value([TINY_PRESET])
    cmp.multiselect(key="cmp.methods").set_value(["ts-update"])
    cmp.number_input(key="cmp.reps").set_value(2).run()
    real = new_app(monkeypatch, tmp_path, page="views/real_study.py")
    for at in sessions:
        at.button(key="btn.run").click().run()
        assert not at.exception, at.exception
    cmp.button(key="btn.cmp_run").click().run()
    assert not cmp.exception, cmp.exception
    running = [j.kind for j in jobs.all_jobs() if j.running]
    assert len(running) >= 4, running  # they run at once (two in the workers, the others queued)
    real.button(key="btn.study_propose").click().run()  # proposed in a worker while the other jobs run
    assert not real.exception, real.exception
    for at in [*sessions, cmp]:
        finish_jobs(at)

    for seed, at in zip(SEEDS, sessions):
        run = jobs.get(at.session_state["run"], "design")
        assert run.status == "finished", run.message
        assert run.config == base.with_overrides(seed=seed)
        want = alone[seed]
        assert run.result.metrics == want.metrics, seed  # every metric equal to the last bit
        assert run.result.recommended_return == want.recommended_return
        np.testing.assert_array_equal(run.result.recommendation.values, want.recommendation.values)
        for got, exp in zip(run.rounds, want.rounds, strict=True):
            np.testing.assert_array_equal(got.returns, exp.returns)
    job = jobs.get(cmp.session_state["compare"], "compare")
    assert job.status == "finished", job.message
    (combo, summary, _), = job.results
    want = [run_study(combo["config"], r).metrics["study_average_return"] for r in range(2)]  # alone, now
    assert list(summary.study_average_return.values) == want
    cached = load_cached_summary(combo["config"], 2, str(tmp_path / "cache"))  # the cache holds the clean numbers
    assert cached is not None and list(cached.study_average_return.values) == want
    # the real study's BO proposal, made beside the other jobs, is the one `bots study next` makes alone
    with redirect_stdout(io.StringIO()):
        assert bots(["study", "next", "--db", str(study), "--out", str(tmp_path / "app-next")]) == 0
    assert {p.name: p.read_bytes() for p in (tmp_path / "app-next").iterdir()} == solo_files


def test_a_misconfigured_worker_pool_is_a_message_on_the_page(monkeypatch, tmp_path):
    """``BOTS_APP_WORKERS`` out of range: a run fails with words, a real study's proposal is an error line - no traceback."""
    from app import jobs, workers

    workers.shutdown()  # the next computation starts a pool under the bad setting
    monkeypatch.setenv("BOTS_APP_WORKERS", "many")
    try:
        at = new_app(monkeypatch, tmp_path)
        load_tiny(at)
        at.button(key="btn.run").click().run()
        finish_jobs(at)
        run = jobs.get(at.session_state["run"], "design")
        assert run.status == "failed" and "BOTS_APP_WORKERS" in run.message, run.message
        assert any("BOTS_APP_WORKERS" in e for e in texts(at.error)), texts(at.error)
        (tmp_path / "studies").mkdir(exist_ok=True)
        create_study(tiny_config(), tmp_path / "studies" / "pilot.db")
        real = new_app(monkeypatch, tmp_path, page="views/real_study.py")
        real.button(key="btn.study_propose").click().run()
        assert not real.exception, real.exception
        assert any("BOTS_APP_WORKERS" in e for e in texts(real.error)), texts(real.error)
    finally:
        monkeypatch.delenv("BOTS_APP_WORKERS")
        workers.shutdown()


def test_a_spawned_worker_that_reimports_the_app_script_draws_nothing():
    """A worker process the server's cluster spawns later (a restart) re-imports the running script as __mp_main__."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    code = ("import runpy, sys; ns = runpy.run_path(sys.argv[1], run_name='__mp_main__'); "
            "print('ok', callable(ns['_app']))")
    done = subprocess.run([sys.executable, "-c", code, str(root / "app" / "main.py")], capture_output=True, text=True,
                          timeout=120, cwd=root)
    assert done.returncode == 0 and done.stdout.strip().endswith("ok True"), done.stderr[-2000:]


def test_a_session_may_run_a_few_jobs_at_once_and_finished_jobs_are_dropped_after_a_while(monkeypatch):
    """Memory stays bounded: a cap on one session's running jobs, and finished jobs dropped after KEEP_FINISHED_S."""
    import threading
    import time
    from dataclasses import dataclass

    import pytest

    from app import jobs

    gate = threading.Event()

    @dataclass
    class Waiting(jobs.Job):
        remote = False  # a server thread is enough here: no worker needed to hold a slot
        kind: str = "waiting"

        def work(self) -> None:
            gate.wait(30)

    monkeypatch.setattr(jobs, "_JOBS", {})
    monkeypatch.setattr(jobs, "_ON_DISK", {})
    monkeypatch.setattr(jobs, "_READ", {})
    started = [jobs.register(Waiting(owner="alice")) for _ in range(jobs.MAX_RUNNING_PER_SESSION)]
    with pytest.raises(jobs.TooManyJobs, match="the most one session may have at once"):
        jobs.register(Waiting(owner="alice"))
    other = jobs.register(Waiting(owner="bob"))  # another session is not held back by alice's jobs
    gate.set()
    for j in [*started, other]:
        j.join(30)
        assert j.status == "finished"
    jobs.register(Waiting(owner="alice")).join(30)  # alice may run again
    for j in started:
        j.finished_at = time.time() - jobs.KEEP_FINISHED_S - 1  # ended long ago
    jobs.register(Waiting(owner="carol")).join(30)
    assert all(jobs.get(j.id) is None for j in started)  # dropped, with their results
    assert jobs.get(other.id) is other  # ended recently: still there


@dataclass
class _Quick(Job):
    """A finished-at-once job with a result worth keeping and a transient field (module level: it pickles)."""

    remote = False
    transient = ("scratch",)
    kind: str = "quick"
    payload: list = field(default_factory=list)
    scratch: dict = field(default_factory=dict)

    def work(self) -> None:
        self.payload = [self.id] * 1000
        self.scratch = {"figure": lambda: None}  # (a lambda does not pickle: the spill must leave it out)
        self.done = self.total


def test_finished_jobs_beyond_a_few_wait_on_disk_and_the_limits_drop_the_oldest(monkeypatch, tmp_path):
    """Memory stays bounded: KEEP_IN_MEMORY finished jobs in memory, the rest on disk (read back on demand), and the
    per-owner and server-wide limits drop the oldest - listed by ``kept`` throughout."""
    from app import jobs

    for name, value in (("_JOBS", {}), ("_ON_DISK", {}), ("_READ", {}), ("KEEP_IN_MEMORY", 3),
                        ("MAX_KEPT_PER_OWNER", 5), ("MAX_JOBS", 8)):
        monkeypatch.setattr(jobs, name, value)
    monkeypatch.setattr(jobs, "_spill_dir", lambda: tmp_path)

    def run(owner: str) -> _Quick:
        job = jobs.register(_Quick(owner=owner))
        job.join(30)
        assert job.status == "finished", job.message
        return job

    alice = [run("alice") for _ in range(5)]
    assert len(jobs.all_jobs()) <= jobs.KEEP_IN_MEMORY + 1  # (the last one finished after the limits were applied)
    on_disk = sorted(p.stem for p in tmp_path.glob("*.pickle"))
    assert on_disk == sorted(j.id for j in alice if j.id not in {k.id for k in jobs.all_jobs()})
    assert len(on_disk) >= 1
    assert [i.id for i in jobs.kept("alice")] == [j.id for j in reversed(alice)]  # every one listed, the newest first
    assert {i.status for i in jobs.kept("alice")} == {"finished"}

    back = jobs.get(alice[0].id, "quick")  # the oldest went to disk first: it is read back, whole
    assert back is not None and back is not alice[0]
    assert (back.payload, back.status, back.owner, back.done) == (alice[0].payload, "finished", "alice", 1)
    assert back.scratch == {}  # a transient field is not kept
    assert jobs.get(alice[0].id) is back  # now in memory again ...
    assert len([j for j in jobs.all_jobs() if not j.running]) <= jobs.KEEP_IN_MEMORY  # ... and another went to disk
    assert jobs.get(alice[1].id, "toy") is None  # the kind is checked before anything is read

    bob = [run("bob") for _ in range(4)]  # 9 finished: the server keeps MAX_JOBS = 8, the oldest (alice's) goes
    kept = {i.id for i in jobs.kept()}
    assert len(kept) == 8 and alice[0].id not in kept and {j.id for j in bob} <= kept
    assert jobs.get(alice[0].id) is None and not (tmp_path / f"{alice[0].id}.pickle").exists()

    monkeypatch.setattr(jobs, "MAX_JOBS", 100)  # now the per-owner limit alone
    more = [run("alice") for _ in range(3)]  # alice now has 7: her MAX_KEPT_PER_OWNER = 5 newest stay
    assert [i.id for i in jobs.kept("alice")] == [j.id for j in reversed([*alice[1:], *more])][:5]
    assert len(jobs.kept("bob")) == 4

    gone = next(i.id for i in jobs.kept() if i.id not in {j.id for j in jobs.all_jobs()})
    (tmp_path / f"{gone}.pickle").unlink()  # removed behind the server's back: the job is gone, no error
    assert jobs.get(gone) is None and gone not in {i.id for i in jobs.kept()}


def test_the_memory_housekeeping_runs_and_the_optional_trace_reports_where_memory_grew(monkeypatch, tmp_path):
    """``release_memory`` (every RELEASE_MEMORY_EVERY_S in the server) and the operator's diagnosis ``$BOTS_TRACE_MEMORY``:
    after its first snapshot, each report names the traced total and the call sites that grew, with their lines."""
    import tracemalloc

    from app import jobs

    jobs.release_memory()
    monkeypatch.setattr(jobs, "TRACE_MEMORY_EVERY_S", 0.0)
    report = tmp_path / "memory.txt"
    trace = jobs._MemoryTrace(str(report))
    try:
        trace.step()  # the first snapshot
        held = [bytearray(100_000) for _ in range(20)]  # 2 MB held from here on
        trace.step()
    finally:
        tracemalloc.stop()
    text = report.read_text(encoding="utf-8")
    assert text.startswith("--- ") and " MB traced " not in text and "traced" in text
    first = text.splitlines()[1]
    assert re.match(r"\+2\.0\d MB \(\+\d+ blocks\), now 2\.0\d MB$", first), text[:600]  # the 20 arrays, and their list
    assert "test_app_isolation.py:" in text  # the line that allocated it
    del held
