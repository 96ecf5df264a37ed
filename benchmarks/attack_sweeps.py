"""The sweeps under attack: hostile schedulers, unbounded grids, ambiguous sweep files, damaged and foreign folders.

    python benchmarks/attack_sweeps.py [--out benchmarks/results/attack_sweeps.json]

``attack(tmp)`` returns one ``{"category": "sweeps", "case", "outcome"}`` per case; an outcome that
starts with "DEFECT" is a bug (a traceback, a hang, a silent wrong result, a read-only command that
wrote, a scheduler's bytes read without a bound). ``benchmarks/store_attack.py`` calls it. Every
case is small (a two-task sweep of TS(Update) on the tiny design) and bounded in time: anything
that could hang runs in a subprocess with a timeout. Listeners are on 127.0.0.1 only.

The full disk is a real one: a 256 KiB tmpfs mounted in a private mount namespace (``unshare -m``,
which needs root or user namespaces); where that is not possible the case says "skipped".
"""

from __future__ import annotations

import hashlib
import json
import os
import resource
import shutil
import signal
import socket
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT / "tests"))
from store_attack import call  # noqa: E402 - bots ARGS in this process, as every category runs it
from sweeps_testing import FIRST, listener, raw, set_metric, sql, sweep_file  # noqa: E402 - shared with the tests

HUGE = """
name = "huge"
repetitions = 10000
methods = ["turbo-qei", "sobol", "bo-qei"]
spaces = ["beta", "beta+sigma", "beta+sigma_a"]
scenarios = ["default", "fast-habituation", "slow-recovery", "noisy-context"]
""" + "".join(f'[[designs]]\nname = "d{i}"\npreset = "tiny-demo.toml"\nvary = {{ field = "schedule.sobol_size", '
              f'values = {list(range(1, 101))} }}\n' for i in range(250))  # 10,000,000,000 tasks
SUBPROCESS_LIMIT_S = 120
DB = "results.sqlite"


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "bots_engine.cli", *args]


def run(args: list[str], timeout: float = SUBPROCESS_LIMIT_S, **kw) -> subprocess.CompletedProcess | str:
    try:
        return subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=timeout, **kw)
    except subprocess.TimeoutExpired:
        return f"DEFECT hang: no answer in {timeout:g} s"


def listing(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir()) if p.is_file()}


def one_message(code, out: str, err: str, must: str = "") -> str:
    if isinstance(code, str):
        return f"DEFECT {code}"
    if "Traceback" in out + err:
        return "DEFECT traceback in the output"
    if code == 0:
        return "DEFECT accepted"
    if err.count("error:") != 1:
        return f"DEFECT {err.count('error:')} messages"
    if must and must not in err:
        return f"refused (exit {code}), message without {must!r}"
    return f"refused, one message (exit {code})"


# ----------------------------------------------------------------------------- schedulers
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def attack_schedulers(tmp: Path) -> list[dict]:
    cases = []
    sweep = sweep_file(tmp)
    values = {"not a url": "not a url", "http://": "http://", "http://127.0.0.1:8787": "http://127.0.0.1:8787",
              "inproc://x": "inproc://x", "empty": "", "tcp://:8786": "tcp://:8786", "port 0": "tcp://127.0.0.1:0",
              "port 99999": "tcp://127.0.0.1:99999", "a path": "tcp://127.0.0.1:1/x", "an unconfigured name": "gpu",
              "tls:// without TLS settings": "tls://127.0.0.1:1",
              "a refused connection": f"tcp://127.0.0.1:{_free_port()}"}
    for name, value in values.items():
        out_dir = tmp / "sched-out"
        shutil.rmtree(out_dir, ignore_errors=True)
        code, out, err = call(["sweep", str(sweep), "--out", str(out_dir), "--scheduler", value])
        outcome = one_message(code, out, err)
        if out_dir.exists() and not outcome.startswith("DEFECT"):
            outcome = "DEFECT the folder was written before the scheduler was checked"
        cases.append({"case": f"--scheduler {name}", "outcome": outcome})
    listeners = {"an HTTP server answering at once": (b"HTTP/1.1 400 Bad Request\r\n\r\n", False),
                 "an HTTP server answering a request (3.5 EiB frame)": (b"HTTP/1.1 400 Bad Request\r\n\r\n", True),
                 "an SSH banner": (b"SSH-2.0-OpenSSH_9.6\r\n", False),
                 "a frame length of 2**64-1": (b"\xff" * 64, False),
                 "a silent listener": (None, False)}
    from bots_engine.sweeps.schedulers import SchedulerError, connect

    for name, (reply, after) in listeners.items():
        port, srv = listener(reply, after)
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        t0 = time.perf_counter()
        try:
            connect(f"tcp://127.0.0.1:{port}", timeout=2)
            outcome = "DEFECT connected to a listener that is not a Dask scheduler"
        except SchedulerError as exc:
            outcome = ("refused, one message (no Dask scheduler answered)" if len(exc.problems) == 1 and
                       "no Dask scheduler answered" in exc.problems[0] else "refused, other message")
        except BaseException as exc:  # noqa: BLE001
            outcome = f"DEFECT {type(exc).__name__}: {str(exc)[:80]}"
        finally:
            srv.close()
        grown = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss
        if grown > 500_000:
            outcome = f"DEFECT peak memory grew {grown / 1024:.0f} MB"
        if time.perf_counter() - t0 > 10:
            outcome = "DEFECT took more than 10 s"
        cases.append({"case": f"connect: {name}", "outcome": outcome})
    port, srv = listener(b"HTTP/1.1 400 Bad Request\r\n\r\n")
    try:
        out_dir = tmp / "sched-http"
        code, out, err = call(["sweep", str(sweep), "--out", str(out_dir), "--scheduler", f"127.0.0.1:{port}"])
        cases.append({"case": "bots sweep --scheduler at an HTTP server",
                      "outcome": one_message(code, out, err, "not a Dask scheduler")})
    finally:
        srv.close()
    return cases


# ----------------------------------------------------------------------------- bounds and ambiguous sweep files
def attack_bounds(tmp: Path, good: Path) -> list[dict]:
    cases = []
    huge = tmp / "huge.toml"
    huge.write_text(HUGE, encoding="utf-8")
    t0 = time.perf_counter()
    done = run(cli("sweep", str(huge), "--out", str(tmp / "huge-out")), timeout=60)
    if isinstance(done, str):
        outcome = done
    elif "Traceback" in done.stderr:
        outcome = "DEFECT traceback"
    elif done.returncode == 2 and "10,000,000,000 tasks, more than the limit of 20,000" in done.stderr:
        outcome = f"refused before expansion, with the count and the limit ({time.perf_counter() - t0:.0f} s)"
    else:
        outcome = f"DEFECT exit {done.returncode}: {done.stderr.strip()[-80:]}"
    cases.append({"case": "bots sweep of 1e10 tasks", "outcome": outcome})
    import tomllib

    from bots_engine.sweeps.spec import count_tasks

    t0 = time.perf_counter()
    n = count_tasks(tomllib.loads(HUGE))
    cases.append({"case": "count_tasks of the 1e10-task sweep (the Scenarios page's call)",
                  "outcome": "counted without expanding" if n == 10**10 and time.perf_counter() - t0 < 1 else
                  f"DEFECT {n} in {time.perf_counter() - t0:.1f} s"})
    folder = tmp / "huge-stored"
    folder.mkdir()
    shutil.copyfile(good / DB, folder / DB)
    with sqlite3.connect(folder / DB) as c:
        c.execute("UPDATE meta SET value = ? WHERE key = 'sweep_toml'", (HUGE,))
    before = listing(folder)
    done = run(cli("report", str(folder), "--out", str(tmp / "huge-report.html")), timeout=60)
    if isinstance(done, str):
        outcome = done
    elif listing(folder) != before:
        outcome = "DEFECT the read-only report wrote into the folder"
    elif "Traceback" in done.stderr:
        outcome = "DEFECT traceback"
    elif done.returncode == 2 and "more than the limit" in done.stderr:
        outcome = "refused, one message with the count"
    else:
        outcome = f"DEFECT exit {done.returncode}"
    cases.append({"case": "bots report on a folder whose stored sweep has 1e10 tasks", "outcome": outcome})
    code, out, err = call(["sweep", str(sweep_file(tmp, reps=3)), "--out", str(tmp / "limited"), "--max-tasks", "2"])
    cases.append({"case": "--max-tasks 2 on a 3-task sweep", "outcome": one_message(code, out, err, "limit of 2")})
    return cases


def attack_files(tmp: Path) -> list[dict]:
    from bots_engine.config import ConfigError
    from bots_engine.sweeps.spec import read_sweep

    cases = []
    mine = tmp / "default.toml"
    mine.write_text('name = "default"\ndescription = "not the shipped default"\n[dynamics]\nhabituation_increment = '
                    "0.5\n", encoding="utf-8")

    def sweep_with(design: str, scenarios: str = '["default", "fast-habituation"]') -> Path:
        path = tmp / f"ambiguous{len(list(tmp.glob('ambiguous*.toml')))}.toml"
        path.write_text(f'name = "a"\nrepetitions = 1\nmethods = ["ts-update"]\nscenarios = {scenarios}\n'
                        f'[[designs]]\nname = "a"\npreset = "tiny-demo.toml"\n{design}\n', encoding="utf-8")
        return path

    files = {"a second file named 'default'": (sweep_with("", '["default", "default.toml"]'), "default.toml"),
             "a file named 'default' alone": (sweep_with("", '["default.toml"]'), "default.toml"),
             "vary seed": (sweep_with('vary = { field = "seed", values = [1, 2] }'), "vary seed"),
             "vary optimiser.method": (sweep_with('vary = { field = "optimiser.method", values = ["sobol", "ts-update"]'
                                                  " }"), "vary optimiser.method"),
             "vary policy.space": (sweep_with('vary = { field = "policy.space", values = ["beta", "beta+sigma"] }'),
                                   "vary policy.space"),
             "vary repetitions": (sweep_with('vary = { field = "repetitions", values = [1, 2] }'), "vary repetitions"),
             "vary a field a scenario sets": (sweep_with('vary = { field = "dynamics.habituation_increment", values = '
                                                         "[0.1, 0.2] }"), "dynamics.habituation_increment"),
             "overrides optimiser.method": (sweep_with('overrides = { optimiser = { method = "sobol" } }'),
                                            "overrides optimiser.method")}
    for name, (path, must) in files.items():
        try:
            read_sweep(path)
            outcome = "DEFECT accepted (a silent wrong result)"
        except ConfigError as exc:
            outcome = "refused, naming it" if must in " ".join(exc.problems) else "refused, without naming it"
        except BaseException as exc:  # noqa: BLE001
            outcome = f"DEFECT {type(exc).__name__}"
        cases.append({"case": f"sweep file: {name}", "outcome": outcome})
    sweep = read_sweep(sweep_with('vary = { field = "schedule.mrt_size", values = [2, 2.0] }', '["default"]'))
    cases.append({"case": "sweep file: vary values [2, 2.0]",
                  "outcome": "one design point" if len(sweep.points) == 1 and len(sweep.tasks) == 1 else
                  f"DEFECT {len(sweep.points)} identical points"})
    return cases


# ----------------------------------------------------------------------------- damaged folders
DAMAGE = {
    "truncated to half": raw(lambda b: b[: len(b) // 2]), "truncated by one page": raw(lambda b: b[:-4096]),
    "truncated to 100 bytes": raw(lambda b: b[:100]), "empty": raw(lambda b: b""),
    "garbage": raw(lambda b: os.urandom(len(b))), "a text file": raw(lambda b: b"hello\n" * 100),
    "garbage in the header": raw(lambda b: os.urandom(100) + b[100:]),
    "a page of garbage": raw(lambda b: b[:8192] + os.urandom(4096) + b[12288:]),
    "bad JSON": sql(f"UPDATE results SET metrics_json = '{{not json' {FIRST}"),
    "deeply nested JSON": sql(f"UPDATE results SET metrics_json = replace(hex(zeroblob(30000)), '00', '[') {FIRST}"),
    "JSON of the wrong shape": sql(f"UPDATE results SET per_round_json = '{{\"a\": 1}}' {FIRST}"),
    "an extra column": sql("ALTER TABLE results ADD COLUMN extra TEXT"),
    "a dropped table": sql("DROP TABLE timings"),
    "a retyped column": sql("DROP TABLE timings; CREATE TABLE timings (key TEXT PRIMARY KEY, seconds TEXT, worker "
                             "TEXT, peak_memory_mb REAL, finished TEXT NOT NULL)"),
    "an unknown table": sql("CREATE TABLE extra (x)"),
    "invalid TOML stored": sql("UPDATE meta SET value = 'name = = 3' WHERE key = 'sweep_toml'"),
    "deeply nested TOML stored": sql("UPDATE meta SET value = 'a = ' || replace(hex(zeroblob(50000)), '00', '[') "
                                      "WHERE key = 'sweep_toml'"),
    "no sweep file stored": sql("DELETE FROM meta WHERE key = 'sweep_toml'"),
    "a planted trigger": sql("CREATE TRIGGER t AFTER INSERT ON results BEGIN UPDATE results SET status = 'done'; END"),
    "a planted view": sql("CREATE VIEW v AS SELECT * FROM results"),
    "a planted index": sql("CREATE INDEX i ON results (status)"),
    "a forged NaN": sql(f"UPDATE results SET metrics_json = json_replace(metrics_json, '$.study_average_return', 0) "
                         f"{FIRST}; UPDATE results SET metrics_json = replace(metrics_json, '\"study_average_return\":0'"
                         f", '\"study_average_return\":NaN') {FIRST}"),
    "a forged +inf": set_metric("json('9e999')"), "a forged -5e300": set_metric("-5e300"),
    "a forged 99999 (above the ceiling)": set_metric("99999.0"), "a forged negative return": set_metric("-3.0"),
    "a forged text metric": set_metric("'lots'"), "a forged boolean metric": set_metric("json('true')"),
    "a forged participant count": sql(f"UPDATE results SET metrics_json = json_set(metrics_json, '$.participants', "
                                       f"999) {FIRST}"),
    "a forged disengagement rate 3": sql(f"UPDATE results SET metrics_json = json_set(metrics_json, "
                                          f"'$.disengagement_rate', 3) {FIRST}"),
    "a forged key": sql(f"UPDATE results SET key = 5 {FIRST}"),
    "a forged status": sql(f"PRAGMA ignore_check_constraints = 1; UPDATE results SET status = 'great' {FIRST}"),
    "a stored preset folder too long to be a path": sql("UPDATE meta SET value = '/' || replace(hex(zeroblob(3000)), "
                                                        "'00', 'x') WHERE key = 'sweep_base'"),
    "a 140 kB metrics cell": sql(f"UPDATE results SET metrics_json = '[' || replace(hex(zeroblob(70000)), '00', '1,')"
                                  f" || '1]' {FIRST}"),
    "a metrics blob": sql(f"UPDATE results SET metrics_json = CAST(metrics_json AS BLOB) {FIRST}"),
}


def attack_damaged(tmp: Path, good: Path, sweep: Path) -> list[dict]:
    from bots_engine.sweeps.report import load_sweep

    reference = {k: r["metrics"] for k, r in load_sweep(good)[1].items()}
    cases = []
    for i, (name, damage) in enumerate(DAMAGE.items()):
        folder = tmp / f"damaged{i}"
        folder.mkdir()
        shutil.copyfile(good / DB, folder / DB)
        damage(folder / DB)
        before = listing(folder)
        code, out, err = call(["report", str(folder), "--out", str(tmp / f"damaged{i}.html")])
        if listing(folder) != before:
            outcome = "DEFECT the read-only report wrote into the folder"
        elif code == 0:
            outcome = "DEFECT reported without a warning"
        else:
            outcome = one_message(code, out, err)
            if not outcome.startswith("DEFECT"):
                outcome = ("refused, one message naming the file and what to do" if str(folder) in err and
                           "bots sweep" in err else "refused, one message without the file or what to do")
        cases.append({"case": f"{name} / report", "outcome": outcome})
        code, out, err = call(["sweep", str(sweep), "--out", str(folder), "--workers", "1"])
        if isinstance(code, str) or "Traceback" in out + err:
            outcome = f"DEFECT {code if isinstance(code, str) else 'traceback'}"
        elif code != 0:
            outcome = one_message(code, out, err)
        else:
            try:
                rows = load_sweep(folder)[1]
            except Exception as exc:  # noqa: BLE001
                rows, outcome = None, f"DEFECT the folder does not read back after the sweep ({type(exc).__name__})"
            if rows is not None:
                numbers = {k: r["metrics"] for k, r in rows.items()}
                moved = list(folder.glob(f"{DB}.damaged-*"))
                kept = out.split(" task(s) already done")[0].rsplit("\n", 1)[-1] if "already done" in out else "?"
                if numbers != reference:
                    outcome = "DEFECT the sweep ended with other numbers than the undamaged folder's"
                elif moved and "warning:" in err:
                    outcome = f"repaired: file moved aside, {kept} valid task(s) kept, the rest rerun"
                elif moved:
                    outcome = "DEFECT moved aside without a warning"
                else:
                    outcome = f"resumed in place ({kept} task(s) kept)"
        cases.append({"case": f"{name} / sweep", "outcome": outcome})
    return cases


def attack_foreign(tmp: Path, sweep: Path) -> list[dict]:
    from bots_engine import storage
    from bots_engine.config import StudyConfig

    cases = []
    folder = tmp / "study-folder"
    folder.mkdir()
    storage.create_study(StudyConfig(), folder / DB)
    before = listing(folder)
    for command in (["report", str(folder), "--out", str(tmp / "foreign.html")],
                    ["sweep", str(sweep), "--out", str(folder), "--workers", "1"]):
        code, out, err = call(command)
        with sqlite3.connect(f"file:{folder / DB}?mode=ro", uri=True) as c:
            tables = {n for (n,) in c.execute("SELECT name FROM sqlite_master")}
        if (folder / DB).read_bytes() != (tmp / "study-folder" / DB).read_bytes() or "results" in tables:
            outcome = "DEFECT the study file was written to"
        elif command[0] == "report" and listing(folder) != before:
            outcome = "DEFECT the read-only report wrote into the folder"
        else:
            outcome = one_message(code, out, err, "bots study store")
        cases.append({"case": f"a study file named results.sqlite / {command[0]}", "outcome": outcome})
    for name, make in (("a folder named results.sqlite", lambda p: p.mkdir()),
                       ("a FIFO named results.sqlite", lambda p: os.mkfifo(p)),
                       ("a link to /dev/zero named results.sqlite", lambda p: p.symlink_to("/dev/zero"))):
        folder = tmp / f"odd{len(cases)}"
        folder.mkdir()
        make(folder / DB)
        done = run(cli("report", str(folder), "--out", str(tmp / "odd.html")), timeout=60)
        outcome = done if isinstance(done, str) else one_message(done.returncode, done.stdout, done.stderr)
        cases.append({"case": f"{name} / report", "outcome": outcome})
    return cases


def attack_readonly(tmp: Path, good: Path) -> list[dict]:
    cases = []
    folder = tmp / "ro"
    folder.mkdir()
    shutil.copyfile(good / DB, folder / DB)
    before = listing(folder)
    code, out, err = call(["report", str(folder), "--out", str(tmp / "ro.html")])
    cases.append({"case": "report on a healthy folder",
                  "outcome": "DEFECT wrote into the folder" if listing(folder) != before else
                  ("report written, folder untouched" if code == 0 else f"DEFECT exit {code}")})
    script = ("import os, sqlite3, sys\nc = sqlite3.connect(sys.argv[1], isolation_level=None)\n"
              "c.execute('PRAGMA cache_size = 1')\nc.execute('BEGIN IMMEDIATE')\n"
              "for i in range(300): c.execute('INSERT INTO meta VALUES (?, ?)', (str(i), 'x' * 3000))\nos._exit(0)\n")
    subprocess.run([sys.executable, "-c", script, str(folder / DB)], check=True)
    before = listing(folder)
    code, out, err = call(["report", str(folder), "--out", str(tmp / "ro2.html")])
    cases.append({"case": "report on a folder with a write killed half-way (a hot journal)",
                  "outcome": "DEFECT wrote into the folder" if listing(folder) != before else
                  ("report written from a private copy, folder untouched" if code == 0 else
                   one_message(code, out, err))})
    return cases


# ----------------------------------------------------------------------------- concurrency, workers, disks, pipes
def attack_runtime(tmp: Path, good: Path, sweep: Path) -> list[dict]:
    cases = []
    folder = tmp / "two"
    four = sweep_file(tmp, reps=4, methods='"turbo-qei"', name="four.toml")
    procs = [subprocess.Popen(cli("sweep", str(four), "--out", str(folder), "--workers", "1"), cwd=ROOT,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = []
    for p in procs:
        try:
            outs.append(p.communicate(timeout=SUBPROCESS_LIMIT_S) + (p.returncode,))
        except subprocess.TimeoutExpired:
            p.kill()
            outs.append(("", "hang", -9))
    ran = sum(int(o[0].split("ran ", 1)[1].split(" task")[0]) for o in outs if "ran " in o[0])
    refused = sum("another sweep is running in this folder" in o[1] for o in outs)
    tracebacks = sum("Traceback" in o[1] for o in outs)
    outcome = ("DEFECT traceback" if tracebacks else "DEFECT hang" if any(o[2] == -9 for o in outs) else
               f"DEFECT {ran} task runs for 8 tasks" if ran > 8 else
               "one ran, the other refused (folder lock)" if refused == 1 else
               "one after the other, no task ran twice")
    cases.append({"case": "two bots sweep on one folder at once", "outcome": outcome})
    from bots_engine.sweeps.analysis import write_tables
    from bots_engine.sweeps.spec import read_sweep
    from bots_engine.sweeps.store import open_results

    tables = tmp / "tables"
    tables.mkdir()
    shutil.copyfile(good / DB, tables / DB)
    spec = read_sweep(sweep)
    errors: list[BaseException] = []

    def write() -> None:
        try:
            with open_results(tables) as results:
                for _ in range(20):
                    write_tables(spec, results, tables)
        except BaseException as exc:  # noqa: BLE001
            errors.append(exc)

    threads = [threading.Thread(target=write) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    left = [p.name for p in tables.iterdir() if p.name.endswith(".tmp")]
    cases.append({"case": "4 x 20 table writes at once in one folder",
                  "outcome": f"DEFECT {type(errors[0]).__name__}" if errors else
                  f"DEFECT temporary files left: {left}" if left else "no collision, nothing left behind"})
    proc = subprocess.Popen(cli("report", str(good), "--out", str(tmp / "pipe.html")), cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()
    try:
        err = proc.stderr.read().decode()
        code = proc.wait(timeout=SUBPROCESS_LIMIT_S)
        outcome = ("ends quietly (exit 0, nothing on stderr)" if code == 0 and not err else
                   f"DEFECT exit {code}: {err.strip()[-80:]}")
    except subprocess.TimeoutExpired:
        proc.kill()
        outcome = "DEFECT hang"
    cases.append({"case": "bots report ... | head -0 (a closed pipe)", "outcome": outcome})
    boom = tmp / "boom.py"
    boom.write_text("raise RuntimeError('this worker must not start')\n", encoding="utf-8")
    done = run(cli("sweep", str(sweep), "--out", str(tmp / "nanny"), "--workers", "2"),
               env={**os.environ, "DASK_DISTRIBUTED__WORKER__PRELOAD": json.dumps([str(boom)])})
    cases.append({"case": "a worker process that dies while the cluster starts",
                  "outcome": done if isinstance(done, str) else one_message(done.returncode, done.stdout, done.stderr,
                                                                            "could not start")})
    cases.append({"case": "a worker killed mid-task (SIGKILL)", "outcome": _lost_worker(tmp)})
    cases.append({"case": "a full disk (a real 256 KiB tmpfs, full)", "outcome": _full_disk(tmp, good, sweep)})
    return cases


def _lost_worker(tmp: Path) -> str:
    from dask.distributed import Client

    from bots_engine.sweeps.runner import local_cluster, run_sweep
    from bots_engine.sweeps.spec import read_sweep

    sweep = read_sweep(sweep_file(tmp, reps=3, methods='"turbo-qei"', name="lost.toml"))
    killed: list[str] = []
    try:
        cluster = local_cluster(2)
        with Client(cluster) as client:
            pids = client.run(os.getpid)

            def progress(_) -> None:
                busy = [w for w, keys in client.processing().items() if keys]
                if not killed and busy:
                    os.kill(pids[busy[0]], signal.SIGKILL)
                    killed.append(busy[0])

            out = run_sweep(sweep, tmp / "lost", client=client, on_progress=progress)
        cluster.close()
    except BaseException as exc:  # noqa: BLE001
        return f"DEFECT {type(exc).__name__}: {str(exc)[:80]}"
    if not killed:
        return "not exercised (no busy worker to kill)"
    return ("retried by the cluster: every task done" if out.failed == 0 and out.ran == len(sweep.tasks) else
            f"recorded as failed ({out.failed}), run again next time")


def _full_disk(tmp: Path, good: Path, sweep: Path) -> str:
    if not shutil.which("unshare"):
        return "skipped (no unshare for a private tmpfs)"
    disk = tmp / "disk"
    disk.mkdir()
    script = f"""
set -u
mount -t tmpfs -o size=256k none {disk} || exit 97
mkdir {disk}/good && cp {good / DB} {disk}/good/{DB}
dd if=/dev/zero of={disk}/filler bs=4k 2>/dev/null
{sys.executable} -m bots_engine.cli sweep {sweep} --out {disk}/new --workers 1; echo "rc new=$?"
{sys.executable} -m bots_engine.cli sweep {sweep_file(tmp, reps=3, name="grow.toml")} --out {disk}/good --workers 1
echo "rc grow=$?"
{sys.executable} -m bots_engine.cli report {disk}/good --out {disk}/rep/report.html; echo "rc report=$?"
echo LISTING; ls -A {disk}/rep {disk}/good
"""
    done = run(["unshare", "-m", "sh", "-c", script], timeout=240)
    if isinstance(done, str):
        return done
    if done.returncode == 97 or "rc new" not in done.stdout:
        return "skipped (no private tmpfs here)"
    if "Traceback" in done.stderr:
        return "DEFECT traceback"
    named = done.stderr.count("is full:")
    listing_ = done.stdout.split("LISTING", 1)[1]
    if ".tmp" in listing_ or "report.html" in listing_:
        return "DEFECT a temporary or empty report left behind"
    if named == 3 and all(f"rc {w}=2" in done.stdout for w in ("new", "grow", "report")):
        return "named as a full disk by sweep (new and grown) and report; nothing left behind"
    return f"DEFECT {named} of 3 messages name the full disk"


# ----------------------------------------------------------------------------- all of it
def attack(tmp: Path) -> list[dict]:
    """Every sweep case above, each ``{"category": "sweeps", "case", "outcome"}``."""
    tmp = Path(tmp)
    tmp.mkdir(parents=True, exist_ok=True)
    sweep = sweep_file(tmp)
    good = tmp / "good"
    code, out, err = call(["sweep", str(sweep), "--out", str(good), "--workers", "1"])
    if code != 0:
        return [{"category": "sweeps", "case": "a healthy two-task sweep", "outcome": f"DEFECT exit {code}: {err[-200:]}"}]
    cases = [{"case": "a healthy two-task sweep", "outcome": "ran"}]
    for sub in ("schedulers", "bounds", "files", "damaged", "foreign", "readonly", "runtime"):
        (tmp / sub).mkdir(exist_ok=True)
    for part in (lambda: attack_schedulers(tmp / "schedulers"), lambda: attack_bounds(tmp / "bounds", good),
                 lambda: attack_files(tmp / "files"), lambda: attack_damaged(tmp / "damaged", good, sweep),
                 lambda: attack_foreign(tmp / "foreign", sweep), lambda: attack_readonly(tmp / "readonly", good),
                 lambda: attack_runtime(tmp / "runtime", good, sweep)):
        cases += part()
    return [{"category": "sweeps", **c} for c in cases]


def main_(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "attack_sweeps.json")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmpdir:
        cases = attack(Path(tmpdir))
    tally = Counter(c["outcome"] for c in cases)
    defects = [c for c in cases if c["outcome"].startswith("DEFECT")]
    for c in cases:
        print(f"  {c['case'][:70]:<70} {c['outcome']}")
    print(f"sweeps: {len(cases)} cases in {time.perf_counter() - t0:.0f} s, {len(defects)} defect(s)")
    for outcome, n in tally.most_common():
        print(f"  {n:4d}  {outcome}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"cases": len(cases), "tally": dict(tally), "defects": defects, "all": cases},
                                   indent=1) + "\n")
    return 1 if defects else 0


if __name__ == "__main__":
    sys.exit(main_())
