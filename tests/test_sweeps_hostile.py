"""Sweeps under hostile input: odd schedulers, unbounded grids, ambiguous sweep files, damaged and foreign folders.

Every case runs the real code on real files (real SQLite files edited behind the store's back, real
listeners on 127.0.0.1, a real tmpfs for the full disk, a real two-worker LocalCluster where a worker
must die) and asserts on the message the user gets.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

import dask
import pandas as pd
import pytest
from sweeps_testing import listener, raw, set_metric, sql, sweep_file

from bots_engine.cli import main
from bots_engine.config import ConfigError, StudyConfig
from bots_engine.sweeps import runner
from bots_engine.sweeps.analysis import write_tables
from bots_engine.sweeps.report import load_sweep
from bots_engine.sweeps.runner import run_sweep
from bots_engine.sweeps.schedulers import SchedulerError, check_address, configured_schedulers, connect, resolve
from bots_engine.sweeps.spec import MAX_TASKS, count_tasks, read_sweep, sweep_from_dict
from bots_engine.sweeps.store import DB_NAME, LOCK_NAME, DamagedResults, ForeignResults, SweepResults, folder_lock, open_results

ROOT = Path(__file__).resolve().parent.parent
def _client():
    from dask.distributed import Client

    return Client(processes=False, n_workers=1, threads_per_worker=1, dashboard_address=None)


def _run(args: list[str], capsys) -> tuple[int, str, str]:
    code = main(args)
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    return code, out, err


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """A finished two-task sweep folder (TS(Update), two repetitions) and its sweep file."""
    tmp = tmp_path_factory.mktemp("hostile")
    path = sweep_file(tmp)
    with _client() as client:
        out = run_sweep(read_sweep(path), tmp / "good", client=client)
    assert out.ran == 2 and out.failed == 0
    return tmp / "good", path


def _copy(good_folder: Path, dest: Path) -> Path:
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(good_folder / DB_NAME, dest / DB_NAME)
    return dest


def _listing(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}


# ----------------------------------------------------------------------------- schedulers
@pytest.mark.parametrize("address, normal", [
    ("tcp://127.0.0.1:8786", "tcp://127.0.0.1:8786"), ("127.0.0.1:8786", "tcp://127.0.0.1:8786"),
    (" TLS://Head.Example:443 ", "tls://Head.Example:443"), ("tcp://[::1]:8786", "tcp://[::1]:8786"),
    ("localhost:08786", "tcp://localhost:8786")])
def test_addresses_are_normalised(address, normal):
    assert check_address(address) == normal


@pytest.mark.parametrize("address, message", [
    ("not a url", "not a Dask scheduler address"), ("http://127.0.0.1:8787", "the scheme 'http://' is not allowed"),
    ("inproc://x", "the scheme 'inproc://' is not allowed"), ("tcp://:8786", "not a Dask scheduler address"),
    ("tcp://127.0.0.1", "not a Dask scheduler address"), ("tcp://127.0.0.1:0", "port must be a whole number 1-65535"),
    ("tcp://127.0.0.1:65536", "port must be"), ("127.0.0.1:http", "port must be"), ("", "not a Dask scheduler"),
    ("tcp://user@127.0.0.1:1", "not a Dask"), ("tcp://127.0.0.1:1/path", "not a Dask"), ("ws://h:1", "scheme")])
def test_odd_addresses_are_one_message_naming_the_value_and_the_allowed_form(address, message):
    with pytest.raises(SchedulerError) as err:
        check_address(address)
    (problem,) = err.value.problems
    assert message in problem and repr(address) in problem and "tcp://HOST:PORT or tls://HOST:PORT" in problem


def test_configured_schedulers_from_the_environment_and_a_file(tmp_path, monkeypatch):
    monkeypatch.delenv("BOTS_DASK_SCHEDULERS", raising=False)
    monkeypatch.delenv("BOTS_DASK_SCHEDULERS_FILE", raising=False)
    assert configured_schedulers() == {}
    monkeypatch.setenv("BOTS_DASK_SCHEDULERS", " gpu=tls://127.0.0.1:8786 , cpu=127.0.0.1:8787,")
    file = tmp_path / "schedulers.toml"
    file.write_text('[schedulers]\nbatch = "tls://127.0.0.1:9000"\ngpu = "tls://127.0.0.1:8786"\n', encoding="utf-8")
    monkeypatch.setenv("BOTS_DASK_SCHEDULERS_FILE", str(file))
    assert configured_schedulers() == {"gpu": "tls://127.0.0.1:8786", "cpu": "tcp://127.0.0.1:8787",
                                       "batch": "tls://127.0.0.1:9000"}
    assert resolve("batch") == ("batch", "tls://127.0.0.1:9000")
    assert resolve("127.0.0.1:1") == ("127.0.0.1:1", "tcp://127.0.0.1:1")
    with pytest.raises(SchedulerError, match="not a configured scheduler name .configured: batch, cpu, gpu"):
        resolve("nope")
    for env, message in [("gpu", "give NAME=ADDRESS"), ("gpu=http://x:1", "'http://' is not allowed"),
                         ("bad name=tcp://x:1", "give NAME=ADDRESS"), ("a=tcp://x:1,a=tcp://y:1", "given twice"),
                         ("gpu=tcp://127.0.0.1:1", "different addresses")]:
        monkeypatch.setenv("BOTS_DASK_SCHEDULERS", env)
        with pytest.raises(SchedulerError) as err:
            configured_schedulers()
        assert message in " ".join(err.value.problems) and "BOTS_DASK_SCHEDULERS" in " ".join(err.value.problems)
    monkeypatch.setenv("BOTS_DASK_SCHEDULERS", "")
    for text, message in [('[schedulers]\nx = 5\n', "must be text"), ("[schedulers\n", "not a valid TOML"),
                          ('[schedulers]\nx = "inproc://a"\n', "inproc"), ('other = 1\n', "unknown key"),
                          ('schedulers = "tcp://a:1"\n', "must be a table")]:
        file.write_text(text, encoding="utf-8")
        with pytest.raises(SchedulerError) as err:
            configured_schedulers()
        assert message in " ".join(err.value.problems) and str(file) in " ".join(err.value.problems)
    monkeypatch.setenv("BOTS_DASK_SCHEDULERS_FILE", str(tmp_path / "missing.toml"))
    with pytest.raises(SchedulerError, match="no such file"):
        configured_schedulers()


@pytest.mark.parametrize("value, message", [
    ("not a url", "not a Dask scheduler address"), ("http://127.0.0.1:8787", "'http://' is not allowed"),
    ("inproc://x", "'inproc://' is not allowed"), ("", "not a Dask scheduler address"),
    ("my-cluster", "not a configured scheduler name (configured: none")])
def test_odd_scheduler_values_on_the_command_line(tmp_path, capsys, monkeypatch, value, message):
    monkeypatch.delenv("BOTS_DASK_SCHEDULERS", raising=False)
    monkeypatch.delenv("BOTS_DASK_SCHEDULERS_FILE", raising=False)
    code, _, err = _run(["sweep", str(sweep_file(tmp_path)), "--out", str(tmp_path / "out"), "--scheduler", value],
                        capsys)
    assert code == 2 and message in err and err.count("error:") == 1
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("reply, after, why", [
    (b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n", False, "not a Dask scheduler"),
    (b"\xff" * 64, False, "not a Dask greeting"),  # a frame length of 2**64 - 1
    (b"SSH-2.0-OpenSSH_9.6\r\n", False, "not a Dask greeting"),
    (b"HTTP/1.1 200 OK\r\n\r\n", True, "sent no Dask greeting"),  # speaks only when spoken to: times out
    (None, False, "sent no Dask greeting")])
def test_a_listener_that_is_not_a_dask_scheduler_is_one_message(reply, after, why):
    import resource

    port, srv = listener(reply, after)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    try:
        with pytest.raises(SchedulerError) as err:
            connect(f"tcp://127.0.0.1:{port}", timeout=1.5)
    finally:
        srv.close()
    assert time.perf_counter() - t0 < 5
    (problem,) = err.value.problems
    assert problem.startswith(f"no Dask scheduler answered at tcp://127.0.0.1:{port} within 1.5 s") and why in problem
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 200_000  # kB: nothing was allocated for it


def test_a_refused_connection_and_a_non_dask_listener_on_the_command_line(tmp_path, capsys):
    port, srv = listener(b"HTTP/1.1 400 Bad Request\r\n\r\n")
    try:
        code, _, err = _run(["sweep", str(sweep_file(tmp_path)), "--out", str(tmp_path / "out"), "--scheduler",
                             f"127.0.0.1:{port}"], capsys)
    finally:
        srv.close()
    assert code == 2 and f"no Dask scheduler answered at tcp://127.0.0.1:{port}" in err and "not a Dask" in err
    assert not (tmp_path / "out").exists()  # refused before the folder was touched


def test_tls_schedulers_use_dasks_security_settings(tmp_path):
    import dask
    from distributed import LocalCluster
    from distributed.security import Security

    sec = Security.temporary()
    with LocalCluster(n_workers=1, processes=False, protocol="tls://", host="127.0.0.1", security=sec,
                      dashboard_address=None) as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tls://127.0.0.1:")
        with pytest.raises(SchedulerError) as err:
            connect(address, timeout=3)
        assert "needs Dask's TLS settings, and none are set" in err.value.problems[0]
        assert "distributed.comm.tls.ca-file" in err.value.problems[0]
        with pytest.raises(SchedulerError, match="sent no Dask greeting"):  # plain tcp to a TLS listener
            connect(address.replace("tls://", "tcp://"), timeout=2)
        settings = {"distributed.comm.tls.ca-file": sec.tls_ca_file, "distributed.comm.tls.client.cert":
                    sec.tls_client_cert, "distributed.comm.tls.client.key": sec.tls_client_key}
        with dask.config.set(settings):
            client = connect(address, timeout=5)
            try:
                assert client.submit(sum, [1, 2]).result(timeout=30) == 3
            finally:
                client.close()
        other = Security.temporary()  # a scheduler whose certificate our CA did not sign
        with dask.config.set({"distributed.comm.tls.ca-file": other.tls_ca_file, "distributed.comm.tls.client.cert":
                              other.tls_client_cert, "distributed.comm.tls.client.key": other.tls_client_key}):
            with pytest.raises(SchedulerError, match="TLS handshake failed"):
                connect(address, timeout=3)
        with dask.config.set({"distributed.comm.tls.ca-file": str(tmp_path / "missing.pem"),
                              "distributed.comm.tls.client.cert": str(tmp_path / "missing.pem")}):
            with pytest.raises(SchedulerError, match="TLS settings cannot be used"):
                connect(address, timeout=3)


def test_a_configured_scheduler_by_name_runs_the_sweep_and_one_without_workers_is_a_message(
        tmp_path, capsys, monkeypatch):
    from distributed import LocalCluster

    monkeypatch.setattr(runner, "CONNECT_TIMEOUT_S", 3.0)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp://", host="127.0.0.1",
                      dashboard_address=None) as cluster:
        monkeypatch.setenv("BOTS_DASK_SCHEDULERS", f"here={cluster.scheduler_address}")
        code, out, _ = _run(["sweep", str(sweep_file(tmp_path)), "--out", str(tmp_path / "named"), "--scheduler",
                             "here"], capsys)
        assert code == 0 and f"running 2 on here ({cluster.scheduler_address})" in out
    with LocalCluster(n_workers=0, processes=False, protocol="tcp://", host="127.0.0.1",
                      dashboard_address=None) as empty:
        code, _, err = _run(["sweep", str(sweep_file(tmp_path)), "--out", str(tmp_path / "none"), "--scheduler",
                             empty.scheduler_address], capsys)
    assert code == 2 and "has no workers" in err and f"dask worker {empty.scheduler_address}" in err


# ----------------------------------------------------------------------------- bounds
HUGE = """
name = "huge"
repetitions = 10000
methods = ["turbo-qei", "sobol", "bo-qei"]
spaces = ["beta", "beta+sigma", "beta+sigma_a"]
scenarios = ["default", "fast-habituation", "slow-recovery", "noisy-context"]
""" + "".join(f'[[designs]]\nname = "d{i}"\npreset = "tiny-demo.toml"\nvary = {{ field = "schedule.sobol_size", '
              f'values = {list(range(1, 101))} }}\n' for i in range(100))


def test_a_sweep_of_ten_billion_tasks_is_refused_before_it_is_expanded(tmp_path, capsys):
    data = tomllib.loads(HUGE)
    t0 = time.perf_counter()
    assert count_tasks(data) == 100 * 100 * 4 * 10 * 10_000 == 4_000_000_000
    assert time.perf_counter() - t0 < 1.0
    path = tmp_path / "huge.toml"
    path.write_text(HUGE, encoding="utf-8")
    t0 = time.perf_counter()
    code, _, err = _run(["sweep", str(path), "--out", str(tmp_path / "out")], capsys)
    assert time.perf_counter() - t0 < 10
    assert code == 2 and "= 4,000,000,000 tasks, more than the limit of 20,000 tasks" in err
    assert "10,000 design points x 4 scenarios x 10 method/space runs x 10,000 repetitions" in err
    assert not (tmp_path / "out").exists()


def test_the_task_limit_is_set_on_the_command_line(tmp_path, capsys):
    path = sweep_file(tmp_path, reps=3)
    data = tomllib.loads(path.read_text())
    assert count_tasks(data) == 3 == len(read_sweep(path).tasks)
    code, _, err = _run(["sweep", str(path), "--out", str(tmp_path / "out"), "--max-tasks", "2"], capsys)
    assert code == 2 and "= 3 tasks, more than the limit of 2 tasks" in err and "--max-tasks" in err
    code, _, err = _run(["sweep", str(path), "--out", str(tmp_path / "out"), "--max-tasks", "0"], capsys)
    assert code == 2 and "--max-tasks: must be 1 or more" in err
    assert MAX_TASKS == 20_000
    smoke = tomllib.loads((ROOT / "presets" / "sweeps" / "smoke.toml").read_text())
    assert count_tasks(smoke) == len(sweep_from_dict(smoke, ROOT / "presets").tasks) == 24
    with pytest.raises(ConfigError, match="repetitions"):
        count_tasks({"methods": ["sobol"], "designs": [{"name": "x"}]})


def test_report_on_a_folder_whose_stored_sweep_is_huge_is_one_message_not_a_hang(good, tmp_path, capsys):
    folder = _copy(good[0], tmp_path / "huge")
    with sqlite3.connect(folder / DB_NAME) as c:
        c.execute("UPDATE meta SET value = ? WHERE key = 'sweep_toml'", (HUGE,))
    before = _listing(folder)
    t0 = time.perf_counter()
    code, _, err = _run(["report", str(folder), "--out", str(tmp_path / "r.html")], capsys)
    assert time.perf_counter() - t0 < 10
    assert code == 2 and "4,000,000,000 tasks, more than the limit of 20,000" in err
    assert _listing(folder) == before and not (tmp_path / "r.html").exists()


# ----------------------------------------------------------------------------- ambiguous sweep files
def _design_sweep(tmp_path: Path, design: str, scenarios: str = '["default"]') -> Path:
    path = tmp_path / "s.toml"
    path.write_text(f'name = "s"\nrepetitions = 1\nmethods = ["ts-update"]\nscenarios = {scenarios}\n'
                    f'[[designs]]\nname = "a"\npreset = "tiny-demo.toml"\n{design}\n', encoding="utf-8")
    return path


def test_a_different_scenario_file_under_a_shipped_name_is_an_error_naming_both_files(tmp_path):
    mine = tmp_path / "default.toml"
    mine.write_text('name = "default"\ndescription = "not the shipped default at all"\n[dynamics]\n'
                    "habituation_increment = 0.5\n", encoding="utf-8")
    shipped = ROOT / "presets" / "scenarios" / "default.toml"
    with pytest.raises(ConfigError) as err:
        read_sweep(_design_sweep(tmp_path, "", '["default", "default.toml"]'))
    text = " ".join(err.value.problems)
    assert "two different files are both named 'default'" in text and str(mine) in text and str(shipped) in text
    with pytest.raises(ConfigError) as err:  # alone, it would be reported as the shipped default
        read_sweep(_design_sweep(tmp_path, "", '["default.toml"]'))
    assert "the name of the shipped scenario" in " ".join(err.value.problems) and str(mine) in err.value.problems[0]
    other = tmp_path / "other.toml"
    other.write_text('name = "mine"\ndescription = "one of two files with one name"\n[dynamics]\n'
                     "habituation_increment = 0.3\n", encoding="utf-8")
    (tmp_path / "other2.toml").write_text(other.read_text().replace("0.3", "0.4"), encoding="utf-8")
    with pytest.raises(ConfigError, match="two different files are both named 'mine'"):
        read_sweep(_design_sweep(tmp_path, "", '["other.toml", "other2.toml"]'))
    shutil.copyfile(shipped, mine)  # the same scenario under its own name twice: one
    sweep = read_sweep(_design_sweep(tmp_path, "", '["default", "default.toml"]'))
    assert [s.name for s in sweep.scenarios] == ["default"] and len(sweep.tasks) == 1


@pytest.mark.parametrize("design, field", [
    ('vary = { field = "seed", values = [1, 2] }', "vary seed"),
    ('vary = { field = "optimiser.method", values = ["sobol", "ts-update"] }', "vary optimiser.method"),
    ('vary = { field = "policy.space", values = ["beta", "beta+sigma"] }', "vary policy.space"),
    ('vary = { field = "repetitions", values = [1, 2] }', "vary repetitions"),
    ('vary = { field = "name", values = ["x", "y"] }', "vary name"),
    ('vary = { field = "optimiser", values = [{ method = "sobol" }] }', "vary optimiser"),
    ('vary = { field = "dynamics.habituation_increment", values = [0.1, 0.2] }', "vary dynamics.habituation_increment"),
    ('overrides = { optimiser = { method = "sobol" } }', "overrides optimiser.method"),
    ('overrides = { seed = 7 }', "overrides seed")])
def test_vary_or_overrides_of_a_field_the_sweep_sets_is_refused_naming_it(tmp_path, design, field):
    path = _design_sweep(tmp_path, design, '["default", "fast-habituation"]')
    with pytest.raises(ConfigError) as err:
        read_sweep(path)
    (problem,) = err.value.problems
    assert f"design 'a': {field}: the sweep itself sets" in problem and "silently overridden" in problem


def test_vary_values_equal_after_normalisation_are_one_point(tmp_path):
    sweep = read_sweep(_design_sweep(tmp_path, 'vary = { field = "schedule.mrt_size", values = [2, 2.0, 3] }'))
    assert [p.label for p in sweep.points] == ["a: mrt_size=2", "a: mrt_size=3"] and len(sweep.tasks) == 2
    sweep = read_sweep(_design_sweep(tmp_path, 'vary = { field = "schedule.batch_sizes", values = ["R4B3", [3, 3]] }'))
    assert len(sweep.points) == 1  # the same schedule written two ways


# ----------------------------------------------------------------------------- damaged folders
DAMAGE = {
    "truncated to half": (raw(lambda b: b[: len(b) // 2]), "damaged"),
    "truncated by one page": (raw(lambda b: b[:-4096]), "damaged"),
    "truncated to 100 bytes": (raw(lambda b: b[:100]), "damaged"),
    "garbage": (raw(lambda b: os.urandom(len(b))), "not an SQLite file"),
    "a page of garbage": (raw(lambda b: b[:8192] + os.urandom(4096) + b[12288:]), "integrity check fails"),
    "bad JSON": (sql("UPDATE results SET metrics_json = '{not json' WHERE rowid = (SELECT min(rowid) FROM results)"),
                 "its stored JSON cannot be read"),
    "deeply nested JSON": (sql("UPDATE results SET metrics_json = replace(hex(zeroblob(30000)), '00', '[') WHERE "
                                "rowid = (SELECT min(rowid) FROM results)"), "its stored JSON cannot be read"),
    "an extra column": (sql("ALTER TABLE results ADD COLUMN extra TEXT"), "extra column(s) ['extra']"),
    "a retyped column": (sql("DROP TABLE timings; CREATE TABLE timings (key TEXT PRIMARY KEY, seconds TEXT, worker "
                              "TEXT, peak_memory_mb REAL, finished TEXT NOT NULL)"), "column(s) of another type"),
    "a planted trigger": (sql("CREATE TRIGGER t AFTER INSERT ON results BEGIN UPDATE results SET status = 'done'; "
                               "END"), "a trigger 't' that bots-engine did not create"),
    "a planted view": (sql("CREATE VIEW v AS SELECT * FROM results"), "a view 'v'"),
    "an unknown table": (sql("CREATE TABLE extra (x)"), "an unknown table 'extra'"),
    "invalid TOML stored": (sql("UPDATE meta SET value = 'name = = 3' WHERE key = 'sweep_toml'"), "not valid TOML"),
    "deeply nested TOML stored": (sql("UPDATE meta SET value = 'a = ' || replace(hex(zeroblob(50000)), '00', '[') "
                                       "WHERE key = 'sweep_toml'"), "not valid TOML"),
    "a forged NaN": (sql("UPDATE results SET metrics_json = replace(metrics_json, '\"study_average_return\": ', "
                          "'\"study_average_return\": NaN, \"x\": ') WHERE rowid = (SELECT min(rowid) FROM results)"),
                     "not the metrics a task stores"),
    "a forged NaN value": (sql("UPDATE results SET metrics_json = json_replace(metrics_json, '$.study_average_return',"
                                " 0) WHERE rowid = (SELECT min(rowid) FROM results); UPDATE results SET metrics_json = "
                                "replace(metrics_json, '\"study_average_return\":0', '\"study_average_return\":NaN') "
                                "WHERE rowid = (SELECT min(rowid) FROM results)"), "study_average_return is NaN"),
    "a forged infinity": (set_metric("json('9e999')"), "infinite"),
    "a forged Infinity literal": (sql("UPDATE results SET metrics_json = replace(metrics_json, "
                                       "'\"disengagement_rate\": ', '\"disengagement_rate\": -Infinity, \"y\": ')"),
                                  "not a finite number"),
    "a forged -5e300": (set_metric("-5e300"), "outside"),
    "a forged 99999": (set_metric("99999.0"), "impossible under its dynamics"),
    "a forged text metric": (set_metric("'lots'"), "str, not a number"),
    "a forged boolean metric": (set_metric("json('true')"), "bool, not a number"),
    "a forged participant count": (sql("UPDATE results SET metrics_json = json_set(metrics_json, '$.participants', "
                                        "999) WHERE rowid = (SELECT min(rowid) FROM results)"), "its schedule has"),
    "a forged key": (sql("UPDATE results SET key = 5 WHERE rowid = (SELECT min(rowid) FROM results)"),
                     "is not a task key"),
    "a forged status": (sql("PRAGMA ignore_check_constraints = 1; UPDATE results SET status = 'great' WHERE rowid = "
                             "(SELECT min(rowid) FROM results)"), "neither done nor failed"),
    "a stored preset folder too long to be a path": (sql("UPDATE meta SET value = '/' || replace(hex(zeroblob(3000)), "
                                                         "'00', 'x') WHERE key = 'sweep_base'"), "cannot be read"),
    "a huge stored metric text": (sql("UPDATE results SET metrics_json = '[' || replace(hex(zeroblob(70000)), '00', "
                                       "'1,') || '1]' WHERE rowid = (SELECT min(rowid) FROM results)"),
                                  "missing, too large or not text"),
}


@pytest.mark.parametrize("name", list(DAMAGE))
def test_report_on_a_damaged_folder_is_one_message_and_writes_nothing(good, tmp_path, capsys, name):
    damage, message = DAMAGE[name]
    folder = _copy(good[0], tmp_path / "damaged")
    damage(folder / DB_NAME)
    before = _listing(folder)
    code, out, err = _run(["report", str(folder), "--out", str(tmp_path / "r.html")], capsys)
    assert code == 2, out
    assert err.count("error:") == 1 and str(folder) in err and message in err
    assert "bots sweep SWEEP.toml --out" in err  # what to do
    assert _listing(folder) == before  # read-only: not a byte changed, no lock, no journal, no table
    assert not (tmp_path / "r.html").exists()
    with pytest.raises(ConfigError):  # the dashboard's call: a ConfigError it shows, not a traceback
        load_sweep(folder)


@pytest.mark.parametrize("name, kept", [("a page of garbage", 2), ("truncated by one page", 2), ("garbage", 0),
                                        ("an extra column", 2), ("a planted trigger", 2), ("a forged 99999", 1),
                                        ("bad JSON", 1), ("a forged NaN value", 1)])
def test_the_next_sweep_keeps_the_readable_finished_tasks_and_moves_the_damaged_file_aside(good, tmp_path, name, kept):
    folder = _copy(good[0], tmp_path / "damaged")
    DAMAGE[name][0](folder / DB_NAME)
    damaged = (folder / DB_NAME).read_bytes()
    warnings: list[str] = []
    with _client() as client:
        out = run_sweep(read_sweep(good[1]), folder, client=client, on_warning=warnings.append)
    assert (out.skipped, out.ran, out.failed) == (kept, 2 - kept, 0)
    (warning,) = warnings
    assert out.warnings == warnings and f"the {kept} finished task(s) that read back valid were copied" in warning
    (aside,) = folder.glob(f"{DB_NAME}.damaged-*")
    assert aside.read_bytes() == damaged and str(aside) in warning  # kept as it was, for whoever investigates
    sweep, rows = load_sweep(folder)  # the folder reads back clean, and its numbers are the undamaged ones
    assert {k: r["metrics"] for k, r in rows.items()} == {k: r["metrics"] for k, r in load_sweep(good[0])[1].items()}


def test_a_study_file_named_results_sqlite_is_refused_and_never_written(tmp_path, capsys):
    from bots_engine import storage

    folder = tmp_path / "folder"
    folder.mkdir()
    storage.create_study(StudyConfig(), folder / DB_NAME)
    before = (folder / DB_NAME).read_bytes()
    code, _, err = _run(["report", str(folder), "--out", str(tmp_path / "r.html")], capsys)
    assert code == 2 and "is not a sweep's results file: it is a bots study store" in err
    assert _listing(folder) == {DB_NAME: before}
    code, _, err = _run(["sweep", str(sweep_file(tmp_path)), "--out", str(folder), "--workers", "1"], capsys)
    assert code == 2 and "bots sweep and bots report leave it untouched" in err
    assert (folder / DB_NAME).read_bytes() == before
    with sqlite3.connect(folder / DB_NAME) as c:
        assert "results" not in {n for (n,) in c.execute("SELECT name FROM sqlite_master")}
    other = tmp_path / "other"
    other.mkdir()
    with sqlite3.connect(other / DB_NAME) as c:
        c.execute("CREATE TABLE notes (x)")
    with pytest.raises(ForeignResults, match="another program's SQLite file"):
        open_results(other)
    (tmp_path / "dir" / DB_NAME).mkdir(parents=True)
    with pytest.raises(ForeignResults, match="not a regular file"):
        open_results(tmp_path / "dir")


def test_report_reads_a_folder_with_an_interrupted_write_without_touching_it(good, tmp_path, capsys):
    folder = _copy(good[0], tmp_path / "hot")
    code = ("import os, sqlite3, sys\nc = sqlite3.connect(sys.argv[1], isolation_level=None)\n"
            "c.execute('PRAGMA cache_size = 1')\nc.execute('BEGIN IMMEDIATE')\n"
            "for i in range(300): c.execute('INSERT INTO meta VALUES (?, ?)', (str(i), 'x' * 3000))\nos._exit(0)\n")
    subprocess.run([sys.executable, "-c", code, str(folder / DB_NAME)], check=True)
    assert (folder / f"{DB_NAME}-journal").stat().st_size > 0  # a hot journal: the write never committed
    before = _listing(folder)
    code, out, _ = _run(["report", str(folder), "--out", str(tmp_path / "r.html")], capsys)
    assert code == 0 and "1 rows" in out
    assert _listing(folder) == before  # rolled back in a private copy, not in the folder


def test_report_never_writes_into_the_folder(good, tmp_path, capsys):
    folder = _copy(good[0], tmp_path / "ro")
    before = _listing(folder)
    mtime = (folder / DB_NAME).stat().st_mtime_ns
    code, _, _ = _run(["report", str(folder), "--out", str(tmp_path / "r.html")], capsys)
    assert code == 0 and _listing(folder) == before and (folder / DB_NAME).stat().st_mtime_ns == mtime
    os.chmod(folder / DB_NAME, 0o444)
    with open_results(folder) as results:
        with pytest.raises(sqlite3.OperationalError):
            results.conn.execute("CREATE TABLE x (y)")
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("r.")) == ["r.csv", "r.html", "r.md"]


# ----------------------------------------------------------------------------- concurrency, workers, disks, pipes
def test_a_second_sweep_on_a_locked_folder_is_refused(good, tmp_path, capsys):
    folder = _copy(good[0], tmp_path / "locked")
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from bots_engine.sweeps.store import "
                               "folder_lock\nwith folder_lock(sys.argv[1]):\n    print('held', flush=True)\n"
                               "    time.sleep(60)\n", str(folder)], stdout=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert holder.stdout.readline().strip() == "held"
        code, _, err = _run(["sweep", str(good[1]), "--out", str(folder), "--workers", "1"], capsys)
        assert code == 2 and f"{folder}: another sweep is running in this folder (process {holder.pid})" in err
        with pytest.raises(ConfigError, match="another sweep is running"):
            SweepResults(folder)
        assert main(["report", str(folder), "--out", str(tmp_path / "r.html")]) == 0  # reading needs no lock
    finally:
        holder.kill()
        holder.wait()
    with folder_lock(folder):  # released when its holder died
        pass
    assert (folder / LOCK_NAME).is_file()


def test_table_writes_use_unique_temporary_names(good, tmp_path):
    folder = _copy(good[0], tmp_path / "tables")
    sweep = read_sweep(good[1])
    errors = []

    def write() -> None:
        try:
            with open_results(folder) as results:
                for _ in range(15):
                    write_tables(sweep, results, folder)
        except Exception as exc:  # noqa: BLE001
            errors.append(exc)

    threads = [threading.Thread(target=write) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert sorted(p.name for p in folder.iterdir()) == sorted([DB_NAME, "per_round.csv", "summary.csv", "tasks.csv"])
    assert pd.read_csv(folder / "tasks.csv")["status"].tolist() == ["done", "done"]


def test_a_worker_killed_mid_task_is_retried_by_the_cluster(tmp_path):
    from dask.distributed import Client

    sweep = read_sweep(sweep_file(tmp_path, reps=3, methods='"turbo-qei"'))
    cluster = runner.local_cluster(2)
    killed: list[str] = []
    try:
        with Client(cluster) as client:
            pids = client.run(os.getpid)
            # (and the workers' statistical profiler is off: its stack trees grew a worker with every job)
            assert set(client.run(dask.config.get, "distributed.worker.profile.enabled").values()) == {False}

            def progress(_) -> None:
                busy = [w for w, keys in client.processing().items() if keys]
                if not killed and busy:
                    os.kill(pids[busy[0]], signal.SIGKILL)
                    killed.append(busy[0])

            out = run_sweep(sweep, tmp_path / "lost", client=client, on_progress=progress)
    finally:
        cluster.close()
    assert killed and (out.ran, out.failed) == (6, 0)
    assert (pd.read_csv(tmp_path / "lost" / "tasks.csv")["status"] == "done").all()


def test_a_worker_that_fails_to_start_is_one_message(tmp_path):
    boom = tmp_path / "boom.py"
    boom.write_text("raise RuntimeError('this worker must not start')\n", encoding="utf-8")
    env = {**os.environ, "DASK_DISTRIBUTED__WORKER__PRELOAD": json.dumps([str(boom)])}
    done = subprocess.run([sys.executable, "-m", "bots_engine.cli", "sweep", str(sweep_file(tmp_path)), "--out",
                           str(tmp_path / "out"), "--workers", "2"], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=180)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert "error: the local Dask cluster could not start (RuntimeError: Nanny failed to start" in done.stderr


def _tmpfs_works() -> bool:
    if not shutil.which("unshare") or not shutil.which("mount"):
        return False
    probe = subprocess.run(["unshare", "-m", "sh", "-c", "d=$(mktemp -d) && mount -t tmpfs -o size=64k none $d"],
                           capture_output=True)
    return probe.returncode == 0


@pytest.mark.skipif(not _tmpfs_works(), reason="needs unshare and mount for a private tmpfs")
def test_a_full_disk_is_named_as_one_and_leaves_no_temporary_file(good, tmp_path):
    disk = tmp_path / "disk"
    disk.mkdir()
    script = f"""
set -u
mount -t tmpfs -o size=256k none {disk}
cp {good[0] / DB_NAME} {disk}/{DB_NAME}
mkdir {disk}/good && mv {disk}/{DB_NAME} {disk}/good/
dd if=/dev/zero of={disk}/filler bs=4k 2>/dev/null
{sys.executable} -m bots_engine.cli sweep {good[1]} --out {disk}/new --workers 1; echo "rc new=$?"
{sys.executable} -m bots_engine.cli sweep {sweep_file(tmp_path, reps=3)} --out {disk}/good --workers 1; echo "rc grow=$?"
{sys.executable} -m bots_engine.cli report {disk}/good --out {disk}/rep/report.html; echo "rc report=$?"
ls -A {disk}/rep {disk}/good
"""
    done = subprocess.run(["unshare", "-m", "sh", "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=240)
    out, err = done.stdout, done.stderr
    assert "rc new=2" in out and "rc grow=2" in out and "rc report=2" in out, out + err
    assert "Traceback" not in err
    assert f"the disk holding {disk}/new is full: results.sqlite could not be written (database or disk is full)" in err
    assert f"the disk holding {disk}/good is full" in err
    assert f"the disk holding {disk}/rep is full: report.html could not be written" in err
    listing = out.split("rc report=2", 1)[1]
    assert ".tmp" not in listing and "report.html" not in listing  # no empty report.html.tmp left behind


def test_a_closed_pipe_ends_the_report_quietly(good, tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "bots_engine.cli", "report", str(good[0]), "--out",
                             str(tmp_path / "r.html")], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # `| head -0`: the reader is gone before anything is printed
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 0
    assert err == "", err  # no "[Errno 32] Broken pipe", no "Exception ignored"
    assert (tmp_path / "r.html").is_file()


def test_damaged_results_seen_by_the_store_directly(good, tmp_path):
    folder = _copy(good[0], tmp_path / "store")
    with SweepResults(folder) as results:
        results.record("f" * 64, None, "ValueError: a failed task of another sweep")
    with open_results(folder) as results:
        assert results.rows()["f" * 64]["error"] == "ValueError: a failed task of another sweep"
    set_metric("-5e300")(folder / DB_NAME)
    with pytest.raises(DamagedResults) as err:
        open_results(folder)
    assert "-5e+300 is outside" in err.value.problems[0] and "keeps the 2 finished task(s)" in err.value.problems[0]
    with SweepResults(folder) as results:  # for writing: moved aside, the valid rows kept (the failed one too)
        assert results.salvage is not None and results.salvage.kept == 2
        assert len(results.rows()) == 2 and results.meta()["sweep_name"] == "hostile"
        assert results.rows()["f" * 64]["status"] == "failed"
