"""Scenario sweeps on a real Dask LocalCluster: invariance to workers, kill and resume, growth, errors, the report."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time
from html.parser import HTMLParser
from pathlib import Path

import pandas as pd
import pytest

from bots_engine.cli import main
from bots_engine.config import ConfigError
from bots_engine.sweeps import runner
from bots_engine.sweeps.report import build_report, write_report
from bots_engine.sweeps.runner import run_sweep
from bots_engine.sweeps.spec import read_sweep

ROOT = Path(__file__).resolve().parent.parent

SWEEP = """
name = "test"
seed = 5
repetitions = {reps}
reference = "ts-update"
methods = ["turbo-qei"]
spaces = ["beta"]
scenarios = ["default", "fast-habituation"]

[[designs]]
name = "tiny"
preset = "tiny-demo.toml"
overrides = {{ schedule = {{ batch_sizes = "{schedule}" }} }}
"""


def _sweep_file(tmp_path: Path, reps: int = 2, schedule: str = "R4B3", name: str = "sweep.toml") -> Path:
    path = tmp_path / name
    path.write_text(SWEEP.format(reps=reps, schedule=schedule), encoding="utf-8")
    return path


def _tables(folder: Path) -> dict[str, bytes]:
    return {n: (folder / n).read_bytes() for n in ("tasks.csv", "summary.csv", "per_round.csv")}


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory):
    """An uninterrupted run on two local workers: the tables every other run must reproduce."""
    tmp = tmp_path_factory.mktemp("sweep-ref")
    sweep = read_sweep(_sweep_file(tmp, reps=3, schedule="R6B3"))
    out = run_sweep(sweep, tmp / "two", workers=2)
    assert out.workers == 2 and out.ran == out.unique == len(sweep.tasks) == 12 and out.failed == 0
    return tmp, sweep, _tables(tmp / "two")


def test_one_worker_and_two_give_identical_tables(reference_run):
    tmp, sweep, tables = reference_run
    out = run_sweep(sweep, tmp / "one", workers=1)
    assert out.workers == 1 and out.ran == 12
    assert _tables(tmp / "one") == tables  # bit for bit, whatever the workers or the order tasks finished in
    tasks = pd.read_csv(tmp / "one" / "tasks.csv")
    assert (tasks["status"] == "done").all() and len(tasks) == 12
    summary = pd.read_csv(tmp / "one" / "summary.csv")
    turbo = summary[(summary["method"] == "turbo-qei") & (summary["scenario"] == "default")].iloc[0]
    # the paired gain is the mean of per-repetition differences against TS(Update)
    mine = tasks[(tasks["method"] == "turbo-qei") & (tasks["scenario"] == "default")].sort_values("rep")
    ref = tasks[(tasks["method"] == "ts-update") & (tasks["scenario"] == "default")].sort_values("rep")
    diff = mine["study_average_return"].to_numpy() - ref["study_average_return"].to_numpy()
    assert turbo["gain_over_reference"] == pytest.approx(diff.mean())
    assert turbo["win_share"] == pytest.approx((diff > 0).mean())
    assert turbo["ceiling"] == pytest.approx(1251.0)  # the tiny design's 10-day episodes: exact DP


def test_killed_sweep_resumes_without_rerunning_finished_tasks(reference_run, tmp_path):
    _, sweep, tables = reference_run
    src = _sweep_file(tmp_path, reps=3, schedule="R6B3")
    out = tmp_path / "killed"
    db = out / "results.sqlite"
    cmd = [sys.executable, "-m", "bots_engine.cli", "sweep", str(src), "--out", str(out), "--workers", "2"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    deadline = time.time() + 180
    done = 0
    while time.time() < deadline and proc.poll() is None:
        try:
            with sqlite3.connect(db, timeout=5) as c:
                done = c.execute("SELECT COUNT(*) FROM results WHERE status = 'done'").fetchone()[0]
        except sqlite3.Error:
            done = 0
        if done >= 3:
            break
        time.sleep(0.1)
    assert proc.poll() is None, "the sweep finished before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)  # the sweep process dies mid-run; its local workers stop on their own
    proc.wait(timeout=30)
    try:
        os.killpg(proc.pid, signal.SIGKILL)  # do not wait for the orphaned workers to notice
    except ProcessLookupError:
        pass
    with sqlite3.connect(db) as c:
        before = dict(c.execute("SELECT key, finished FROM results WHERE status = 'done'"))
        assert c.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    assert 3 <= len(before) < 12
    again = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stdout + again.stderr
    assert f"{len(before)} task(s) already done" in again.stdout
    with sqlite3.connect(db) as c:
        after = dict(c.execute("SELECT key, finished FROM results WHERE status = 'done'"))
    assert {k: after[k] for k in before} == before  # no finished task ran again
    assert len(after) == 12
    assert _tables(out) == tables  # the resumed sweep ends exactly where an uninterrupted one does


def test_a_grown_sweep_reuses_what_is_there(reference_run, tmp_path):
    _, sweep, _ = reference_run
    small = read_sweep(_sweep_file(tmp_path, reps=1, schedule="R6B3"))
    first = run_sweep(small, tmp_path / "grow", workers=2)
    assert first.ran == 4
    bigger = read_sweep(_sweep_file(tmp_path, reps=2, schedule="R6B3"))
    second = run_sweep(bigger, tmp_path / "grow", workers=2)
    assert (second.skipped, second.ran) == (4, 4)  # only repetition 1 ran
    tasks = pd.read_csv(tmp_path / "grow" / "tasks.csv")
    full = pd.read_csv(reference_run[0] / "two" / "tasks.csv")
    merged = tasks.merge(full, on=["design", "scenario", "method", "space", "rep"], suffixes=("", "_ref"))
    assert len(merged) == 8
    assert (merged["study_average_return"] == merged["study_average_return_ref"]).all()
    nothing = run_sweep(bigger, tmp_path / "grow", workers=2)
    assert nothing.ran == 0 and nothing.skipped == 8


@pytest.mark.parametrize("change, message", [
    ('scenarios = ["default", "fast-habituation"]', "no such scenario"),
    ('preset = "tiny-demo.toml"', "not found next to the sweep file"),
    ('methods = ["turbo-qei"]', "unknown method"),
    ('spaces = ["beta"]', "unknown space"),
    ('repetitions = 2', "repetitions"),
])
def test_every_bad_sweep_file_is_one_clear_message_before_anything_runs(tmp_path, capsys, change, message):
    broken = {
        'scenarios = ["default", "fast-habituation"]': 'scenarios = ["default", "sunny-days"]',
        'preset = "tiny-demo.toml"': 'preset = "no-such-design.toml"',
        'methods = ["turbo-qei"]': 'methods = ["turbo-magic"]',
        'spaces = ["beta"]': 'spaces = ["gamma"]',
        'repetitions = 2': 'repetitions = 0',
    }[change]
    path = _sweep_file(tmp_path)
    path.write_text(path.read_text().replace(change, broken), encoding="utf-8")
    with pytest.raises(ConfigError) as err:
        read_sweep(path)
    assert message in " ".join(err.value.problems)
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    printed = capsys.readouterr().err
    assert message in printed and "Traceback" not in printed
    assert not (tmp_path / "out").exists()  # nothing ran, nothing was written


def test_empty_grid_missing_file_and_unreachable_scheduler(tmp_path, capsys):
    path = _sweep_file(tmp_path)
    path.write_text(path.read_text().replace('scenarios = ["default", "fast-habituation"]', "scenarios = []"))
    with pytest.raises(ConfigError, match="scenarios"):
        read_sweep(path)
    assert main(["sweep", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "does not exist" in capsys.readouterr().err
    good = _sweep_file(tmp_path, name="good.toml")
    import socket

    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert main(["sweep", str(good), "--out", str(tmp_path / "o2"), "--scheduler", f"tcp://127.0.0.1:{port}"]) == 2
    err = capsys.readouterr().err
    assert "no Dask scheduler answered" in err and "Traceback" not in err
    assert main(["sweep", str(good), "--out", str(tmp_path / "o3"), "--workers", "0"]) == 2
    assert "--workers: must be 1 or more" in capsys.readouterr().err


def test_a_failing_task_is_recorded_and_the_sweep_goes_on(tmp_path, monkeypatch):
    from dask.distributed import Client

    real = runner.run_task

    def flaky(config_json: str, repetition: int) -> dict:
        if repetition == 1 and '"ts-update"' in config_json:
            raise ValueError("the GP fit did not converge")
        return real(config_json, repetition)

    monkeypatch.setattr(runner, "run_task", flaky)
    sweep = read_sweep(_sweep_file(tmp_path))
    with Client(processes=False, n_workers=1, threads_per_worker=1, dashboard_address=None) as client:
        out = run_sweep(sweep, tmp_path / "flaky", client=client)
    assert (out.ran, out.failed) == (8, 2)
    tasks = pd.read_csv(tmp_path / "flaky" / "tasks.csv")
    failed = tasks[tasks["status"] == "failed"]
    assert set(failed["method"]) == {"ts-update"} and set(failed["rep"]) == {1}
    assert failed["error"].str.contains("did not converge").all()
    html = build_report(tmp_path / "flaky")
    assert "2 task(s) raised" in html and "did not converge" in html
    monkeypatch.setattr(runner, "run_task", real)
    retry = run_sweep(sweep, tmp_path / "flaky", workers=1)
    assert (retry.skipped, retry.ran, retry.failed) == (6, 2, 0)  # failed tasks are tried again


def test_report_is_html_that_holds_the_table(reference_run, tmp_path):
    folder = reference_run[0] / "two"
    html_path, csv_path = write_report(folder, tmp_path / "report.html")
    html = html_path.read_text(encoding="utf-8")

    class Parser(HTMLParser):
        tags: list[str] = []

        def handle_starttag(self, tag, attrs):
            self.tags.append(tag)

    parser = Parser()
    parser.feed(html)
    assert {"html", "h1", "table", "script", "pre"} <= set(parser.tags)
    summary = pd.read_csv(csv_path)
    assert len(summary) == 4  # 1 design × 2 scenarios × (TuRBO, TS(Update))
    for _, r in summary.iterrows():
        assert f"{r['study_average_return']:,.1f}" in html
        if r["method"] == "turbo-qei":
            assert f"{r['gain_over_reference']:+,.1f}" in html
    for heading in ("Operating characteristics", "Which design holds up", "Monte Carlo convergence", "Reproduce",
                    "Each scenario's ceiling", "Versions", "Protocol summary", "Verdict: each design against TS(Update)"):
        assert heading in html
    # the protocol summary beside the report states the table's verdicts
    words = html_path.with_suffix(".md").read_text(encoding="utf-8")
    for _, r in summary[summary["method"] == "turbo-qei"].iterrows():
        assert f"gain {r['gain_over_reference']:+,.1f} (95% interval {r['gain_lo95']:+,.1f} to {r['gain_hi95']:+,.1f})" \
            in words
        assert f"{r['scenario']}, tiny, TuRBO(qEI), beta: " in words
    assert "## Which design to pick" in words and "## Monte Carlo caveats" in words
    assert 'preset = "tiny-demo.toml"' in html and "[dynamics]" in html  # the sweep file and the resolved configs
    assert main(["report", str(tmp_path / "missing"), "--out", str(tmp_path / "r.html")]) == 2
