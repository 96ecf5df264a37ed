"""An attack on the study store and its inputs, tallied: how each case ended (a script, not a test).

    python benchmarks/store_attack.py [--kills 24] [--out benchmarks/results/store_attack.json]

Seven categories, each case ending in one named outcome; any outcome whose name starts with
"DEFECT" is a bug (a traceback, a store changed by a refused command, a half-written round, a
proposal that depends on the machine):

1. configs: hostile files (deep nesting, binary, empty, a folder, too large) and hostile values in
   every section (negative, zero, huge, NaN, infinity, text, wrong shapes, far dates). A config that
   validates is run as a tiny study (with the method the field belongs to) and must end with finite
   returns and a study plan; a refusal must name the field.
2. decision logs: a valid simulated log of the pending round, mutated cell by cell and in its
   structure; a rejected log must name line/column and leave the store byte-identical.
3. kill -9 during writes: ``next``, ``simulate-round`` and ``record`` killed at seeded random
   moments; after each, integrity ok, the store old or new, reads work; the finished study equals
   the unkilled one.
4. concurrent writers: 2-4 processes at once on one store; exactly one writes, the others say why.
5. damaged and hostile study files x 5 subcommands (status, export, next, simulate-round, verify).
6. determinism: ``next`` under 1, 2 and 4 threads, and ``bots run --workers 1`` vs ``2``.
7. planted links and folders: symbolic links where ``next``/``export`` write.
8. sweeps (``benchmarks/attack_sweeps.py``): scheduler addresses, unbounded grids, duplicate
   scenario names and ``vary`` over fields the sweep sets, damaged and foreign sweep folders,
   concurrent sweeps on one folder, a full disk, a closed pipe.
9. study-store inputs (``benchmarks/attack_store_inputs.py``): silent migrations, deleted events
   and rounds, decision logs of 32k-500k columns or 46 MB of duplicates, forged cache entries.
10. the dashboard (``benchmarks/attack_app.py``): forged widget values (a scheduler address, folders
   outside the server's, study paths and links), a Markdown design name, the page icon, stopping
   another session's run, a 2,070,000-task grid on the page, two runs at once.

A case that has not ended within its own time limit counts as a hang (a DEFECT).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import json
import math
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np
import tomli_w

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bots_engine import storage  # noqa: E402
from bots_engine.cli import main  # noqa: E402
from bots_engine.config import StudyConfig  # noqa: E402
from bots_engine.export.tables import study_plan  # noqa: E402
from bots_engine.storage.store import StoreError, StudyStore  # noqa: E402

BASE = {"name": "attack", "seed": 5,
        "schedule": {"mrt_size": 4, "sobol_size": 3, "batch_sizes": "R4B3", "episode_length": 8},
        "optimiser": {"mc_samples": 16, "num_restarts": 1, "raw_samples": 16, "max_iterations": 8, "ts_candidates": 64,
                      "recommendation_participants": 5},
        "baselines": {"dqn": {"hidden_sizes": [8], "batch_size": 8}, "ppo": {"actor_hidden_sizes": [8],
                                                                            "critic_hidden_sizes": [8]},
                      "reinforce": {"hidden_size": 8}}}
RUN_LIMIT_S = 300  # a validated tiny config that has not finished by then counts as a hang
SUBCOMMANDS = [["status"], ["export", "--out", "{tmp}/export"], ["next", "--out", "{tmp}/next"], ["simulate-round"],
               ["verify"]]


def call(args: list[str]) -> tuple[int | str, str, str]:
    """``bots ARGS`` in this process: (exit code or 'traceback: ...', stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code: int | str = main(args)
        except SystemExit as exc:  # argparse
            code = int(exc.code or 0)
        except BaseException as exc:  # noqa: BLE001 - anything escaping main is a defect
            code = f"traceback: {type(exc).__name__}: {str(exc)[:120]}"
    return code, out.getvalue(), err.getvalue()


def fingerprint(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else "-"


def deep_set(raw: dict, dotted: str, value) -> dict:
    out = json.loads(json.dumps(raw))
    *sections, key = dotted.split(".")
    node = out
    for s in sections:
        node = node.setdefault(s, {})
    node[key] = value
    return out


# ----------------------------------------------------------------------------- 1. configs
HOSTILE_VALUES = [-1, 0, 10**12, 1e308, float("nan"), float("inf"), "lots", [], [1, 2, 3, 4, 5, 6, 7, 8, 9]]
FIELDS = {  # field -> the method that uses it (None: every method)
    "seed": None, "repetitions": None, "dynamics.generic_reward": None, "dynamics.tailored_reward": None,
    "dynamics.disengagement_threshold": None, "dynamics.context_noise": None, "dynamics.step_noise_sd": None,
    "dynamics.stochastic_concentration": None, "dynamics.baseline_steps": None,
    "schedule.mrt_size": None, "schedule.sobol_size": None, "schedule.batch_sizes": None,
    "schedule.episode_length": None, "schedule.days_between_rounds": None, "schedule.budget": None,
    "policy.beta_bounds": None, "policy.sigma_bounds": None, "policy.reward_noise_sd": None,
    "policy.prior_variance": None, "policy.probability_nodes": None,
    "optimiser.mc_samples": None, "optimiser.raw_samples": None, "optimiser.recommendation_participants": None,
    "optimiser.trust_region.length_min": None, "optimiser.gp.lengthscale_prior": None,
    "optimiser.budget_aware.explore_power": "bots-budget", "optimiser.budget_aware.min_restart_rounds": "bots-budget",
    "baselines.dqn.hidden_sizes": "dqn", "baselines.dqn.buffer_size": "dqn", "baselines.dqn.batch_size": "dqn",
    "baselines.ppo.actor_hidden_sizes": "ppo", "baselines.ppo.horizon": "ppo", "baselines.reinforce.hidden_size":
        "reinforce",
}
SPECIAL_FIELD = {"an unknown section": "nonsense", "an unknown key": "schedule.mrt_sizes"}  # else the name's first word
SPECIAL = {
    "dynamics.day_one_hot + 365 days": {"dynamics": {"day_one_hot": True}, "schedule": {"episode_length": 365}},
    "schedule.start_date 9999-12-01": {"schedule": {"start_date": "9999-12-01"}},
    "schedule.start_date 1066-10-14": {"schedule": {"start_date": "1066-10-14"}},
    "schedule.batch_sizes 1e9": {"schedule": {"batch_sizes": [1_000_000_000]}},
    "schedule.batch_sizes R1000B1000": {"schedule": {"batch_sizes": "R1000B1000"}},
    "policy.reward_noise_sd 1e-300": {"policy": {"reward_noise_sd": 1e-300}},
    "optimiser.method unknown": {"optimiser": {"method": "turbo-qxx"}},
    "an unknown section": {"nonsense": {"a": 1}},
    "an unknown key": {"schedule": {"mrt_sizes": 4}},
}


def config_files(tmp: Path) -> dict[str, Path]:
    cases = {"nested 100k deep": "[a]\nb = " + "[" * 100_000 + "]" * 100_000 + "\n", "binary bytes": b"\xff\xfe\x00\x89PNG",
             "empty": "", "comments only": "# nothing\n", "2 MB": "# " + "x" * 2_000_000 + "\n",
             "not TOML": "name = = 3\n", "a TOML array at the top": "x = [1, [2, [3]]]\n", "a folder": None,
             "UTF-8 BOM then a valid config": "\ufeff" + tomli_w.dumps(BASE)}
    out = {}
    for name, content in cases.items():
        p = tmp / f"file_{len(out)}.toml"
        if content is None:
            p.mkdir()
        elif isinstance(content, bytes):
            p.write_bytes(content)
        else:
            p.write_text(content, encoding="utf-8")
        out[name] = p
    return out


def config_outcome(raw_or_path, tmp: Path, field: str | None) -> str:
    path = raw_or_path if isinstance(raw_or_path, Path) else tmp / "case.toml"
    if not isinstance(raw_or_path, Path):
        try:
            path.write_text(tomli_w.dumps(raw_or_path), encoding="utf-8")
        except (TypeError, ValueError):
            return "not expressible in TOML (skipped)"
    code, _, err = call(["validate", str(path)])
    if isinstance(code, str):
        return f"DEFECT {code}"
    if code != 0:
        if "Traceback" in err:
            return "DEFECT traceback in the message"
        if field is None or field.split(".")[-1] in err:
            return "refused, naming the field"
        parts = field.split(".")
        if any(f"{'.'.join(parts[:k])}:" in err for k in range(1, len(parts))):
            return "refused, naming the field's section"
        return "refused, message without the field"
    out = tmp / "run-out"
    shutil.rmtree(out, ignore_errors=True)
    try:  # a separate process with a time limit: a config that validates must also finish
        done = subprocess.run(cli("run", str(path), "--reps", "1", "--workers", "1", "--out", str(out)), cwd=ROOT,
                              capture_output=True, text=True, timeout=RUN_LIMIT_S)
    except subprocess.TimeoutExpired:
        return f"DEFECT validated but did not finish in {RUN_LIMIT_S} s"
    if done.returncode != 0 or "Traceback" in done.stderr:
        return f"DEFECT validated but the run failed: {done.stderr.strip().splitlines()[-1][:80] if done.stderr else ''}"
    summary = json.loads((out / "summary.json").read_text())
    if not math.isfinite(summary["study_average_return"]["mean"]):
        return "DEFECT validated but non-finite returns"
    study_plan(StudyConfig.from_toml(path))
    return "valid, ran to the end"


def attack_configs(tmp: Path) -> list[dict]:
    cases = []
    for name, path in config_files(tmp).items():
        cases.append({"case": f"file: {name}", "outcome": config_outcome(path, tmp, None)})
    for field, method in FIELDS.items():
        base = deep_set(BASE, "optimiser.method", method) if method else BASE
        for value in HOSTILE_VALUES:
            raw = deep_set(base, field, value)
            cases.append({"case": f"{field} = {value!r}"[:80], "outcome": config_outcome(raw, tmp, field)})
    for name, patch in SPECIAL.items():
        raw = json.loads(json.dumps(BASE))
        for section, values in patch.items():
            raw.setdefault(section, {}).update(values)
        cases.append({"case": name, "outcome": config_outcome(raw, tmp, SPECIAL_FIELD.get(name, name.split(" ")[0]))})
    return cases


# ----------------------------------------------------------------------------- 2. decision logs
def make_study(tmp: Path, name: str, rounds_recorded: int = 1) -> Path:
    db = tmp / f"{name}.db"
    storage.create_study(StudyConfig.from_dict(BASE), db)
    for _ in range(rounds_recorded):
        storage.next_round(db, tmp / f"{name}-round")
        storage.simulate_round(db)
    storage.next_round(db, tmp / f"{name}-round")
    return db


def valid_log(db: Path, tmp: Path) -> list[list[str]]:
    copy = tmp / "log-source" / db.name
    copy.parent.mkdir(exist_ok=True)
    shutil.copyfile(db, copy)
    rep = storage.simulate_round(copy)
    text = (copy.parent / f"{copy.name}.logs" / f"round_{rep.round_index}.csv").read_text()
    return [line.split(",") for line in text.splitlines()]


def log_mutations(rows: list[list[str]]) -> dict[str, bytes]:
    header, body = rows[0], rows[1:]

    def text(rs: list[list[str]], sep: str = ",", end: str = "\n") -> bytes:
        return (end.join(sep.join(r) for r in rs) + end).encode("utf-8")

    def cell(col: str, value: str, row: int = 2) -> bytes:
        rs = [list(r) for r in rows]
        rs[row][header.index(col)] = value
        return text(rs)

    cases: dict[str, bytes] = {}
    for col in header:
        for label, value in (("empty", ""), ("text", "abc"), ("NaN", "nan"), ("infinity", "inf"), ("negative", "-5"),
                             ("huge", "1e309"), ("fullwidth digit", "５"), ("Arabic-Indic digit", "٣")):
            cases[f"{col}: {label}"] = cell(col, value)
    cases["action out of range"] = cell("action", "4")
    cases["probability above 1"] = cell("probability", "1.5") if "probability" in header else b""
    cases["a participant of another round"] = cell("participant", "0")
    cases["day past the episode"] = cell("day", "99")
    cases["a duplicated row"] = text([header, *body, body[0]])
    cases["a participant missing"] = text([header] + [r for r in body if r[0] != body[0][0]])
    cases["a missing column"] = text([r[:-1] for r in rows])
    cases["an extra column"] = text([[*r, "x"] for r in rows])
    cases["the header twice"] = text([header, header, *body])
    cases["header only"] = text([header])
    cases["empty file"] = b""
    cases["binary junk"] = os.urandom(2048)
    cases["Latin-1 bytes"] = text(rows).replace(b"participant", "participänt".encode("latin-1"))
    cases["semicolon separated"] = text(rows, sep=";")
    cases["CRLF line endings (benign)"] = text(rows, end="\r\n")
    cases["UTF-8 BOM (benign)"] = b"\xef\xbb\xbf" + text(rows)
    cases["columns reordered (benign)"] = text([r[::-1] for r in rows])
    cases["300,003 problems"] = text([header] + [[body[0][0], str(d), "x", *body[0][3:]] for d in range(100_001)])
    return {k: v for k, v in cases.items() if v}


def attack_logs(tmp: Path) -> list[dict]:
    db = make_study(tmp, "logs")
    rows = valid_log(db, tmp)
    cases = []
    for name, data in log_mutations(rows).items():
        work = tmp / "log-case.db"
        shutil.copyfile(db, work)
        before = fingerprint(work)
        try:
            rep = storage.record(work, data, source_name="case.csv")
        except StoreError as exc:
            cases.append({"case": name, "outcome": "refused before validation: " + str(exc).split(": ", 1)[-1][:50]})
            continue
        except Exception as exc:  # noqa: BLE001
            cases.append({"case": name, "outcome": f"DEFECT {type(exc).__name__}: {exc}"[:100]})
            continue
        if rep.status == "rejected":
            named = all(e.line is not None or e.column for e in rep.errors) and rep.errors
            unchanged = fingerprint(work) == before
            outcome = ("DEFECT rejected but the store changed" if not unchanged else
                       "rejected, line/column named, store unchanged" if named else
                       "rejected with one whole-file message, store unchanged")
            cases.append({"case": name, "outcome": outcome, "errors": rep.error_count})
        else:
            ok = StudyStore.open(work, readonly=True).verify(full=True).ok
            warned = " with a warning" if rep.warnings else ""
            cases.append({"case": name, "outcome": f"{rep.status}{warned}, store verified" if ok else
                          "DEFECT recorded, unverified", "warnings": rep.warnings})
    return cases


# ----------------------------------------------------------------------------- 3. kill -9
def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "bots_engine.cli", *args]


def attack_kills(tmp: Path, kills: int) -> list[dict]:
    cfg = StudyConfig.from_dict(BASE)
    db = tmp / "kill.db"
    storage.create_study(cfg, db)
    logs = tmp / "kill-logs"
    rng = np.random.default_rng(11)
    cases, done = [], 0
    for _ in range(10 * kills + 40):
        with StudyStore.open(db, readonly=True) as store:
            recorded = sum(r.status == "recorded" for r in store.rounds())
            pending = store.pending_round()
        if recorded == cfg.schedule.num_rounds:
            break
        if pending is None:
            cmd = cli("study", "next", "--db", str(db), "--out", str(tmp / "kill-out"))
        elif rng.random() < 0.5:
            cmd = cli("study", "simulate-round", "--db", str(db))
        else:  # record a log made on a copy (what a site would upload)
            copy = logs / f"r{pending.round_index}.db"
            logs.mkdir(exist_ok=True)
            shutil.copyfile(db, copy)
            rep = storage.simulate_round(copy)
            cmd = cli("study", "record", "--db", str(db), str(logs / f"{copy.name}.logs" / f"round_{rep.round_index}.csv"))
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        killed = False
        if done < kills:
            time.sleep(float(rng.uniform(1.2, 3.8)))
            if proc.poll() is None:
                proc.send_signal(signal.SIGKILL)
                killed, done = True, done + 1
        proc.wait(timeout=300)
        if not killed:
            continue
        with sqlite3.connect(db) as c:
            integrity = c.execute("PRAGMA integrity_check").fetchone()[0]
        with StudyStore.open(db, readonly=True) as store:
            now = sum(r.status == "recorded" for r in store.rounds())
            now_pending = store.pending_round()
            verified = store.verify(full=True).ok
        state = ("old" if (now, now_pending is None) == (recorded, pending is None) else "new")
        ok = integrity == "ok" and verified and now in (recorded, recorded + 1)
        what = Path(cmd[4]).name if cmd[3] == "study" else cmd[4]
        cases.append({"case": f"kill -9 during {cmd[4]} ({what})", "outcome": f"integrity ok, verified, {state} state"
                      if ok else f"DEFECT integrity {integrity}, verified {verified}"})
    reference = np.concatenate([r.returns for r in _simulated(cfg)])
    with StudyStore.open(db, readonly=True) as store:
        got = dict(store.query("SELECT slot, return_value FROM returns"))
    same = len(got) == reference.size and all(got[s] == reference[s] for s in range(reference.size))
    cases.append({"case": f"the study after {done} kills vs the unkilled study",
                  "outcome": "identical returns for every participant" if same else "DEFECT the study differs"})
    return cases


def _simulated(cfg: StudyConfig):
    from bots_engine.study.core import Study
    from bots_engine.study.simulated import simulated_rounds

    return simulated_rounds(Study(cfg))


# ----------------------------------------------------------------------------- 4. concurrent writers
def attack_concurrency(tmp: Path) -> list[dict]:
    base = make_study(tmp, "conc")
    rows = valid_log(base, tmp)
    log_a = tmp / "a.csv"
    log_a.write_text("\n".join(",".join(r) for r in rows) + "\n")
    rows_b = [list(r) for r in rows]
    rows_b[1][rows[0].index("reward")] = "123.5"
    log_b = tmp / "b.csv"
    log_b.write_text("\n".join(",".join(r) for r in rows_b) + "\n")
    scenarios = {
        "2 x record of the same log": [["record", str(log_a)]] * 2,
        "4 x record of the same log": [["record", str(log_a)]] * 4,
        "record A and record B at once": [["record", str(log_a)], ["record", str(log_b)]],
        "3 x simulate-round": [["simulate-round"]] * 3,
        "record and simulate-round": [["record", str(log_a)], ["simulate-round"]],
        "record and status": [["record", str(log_a)], ["status"]],
        "record and export": [["record", str(log_a)], ["export", "--out", str(tmp / "conc-export")]],
    }
    cases = []
    for name, commands in scenarios.items():
        db = tmp / "conc-case.db"
        shutil.copyfile(base, db)
        procs = [subprocess.Popen(cli("study", c[0], "--db", str(db), *c[1:]), cwd=ROOT, stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True) for c in commands]
        results = [(p.wait(timeout=300), *p.communicate()) for p in procs]
        tracebacks = sum("Traceback" in out + err for _, out, err in results)
        with StudyStore.open(db, readonly=True) as store:
            sources = len(store.sources(active_only=True))
            verified = store.verify(full=True).ok
        writers = sum(c[0] in ("record", "simulate-round") for c in commands)
        if tracebacks or not verified or sources != 2:  # round 0's log and exactly one for the pending round
            outcome = f"DEFECT tracebacks {tracebacks}, verified {verified}, {sources} logs"
        else:
            said = [(out + err).strip().splitlines()[-1][:70] for code, out, err in results if code != 0]
            outcome = f"one of {writers} writer(s) recorded; " + (f"others: {said[0]!r}" if said else "others agreed")
        cases.append({"case": name, "outcome": outcome})
    return cases


# ----------------------------------------------------------------------------- 5. damaged and hostile files
DAMAGE_SQL = {
    "undecodable config": "UPDATE study SET config_toml = CAST(x'ff00fe' AS TEXT)",
    "a renamed column": "ALTER TABLE rounds RENAME COLUMN recorded TO recorded_at",
    "a dropped column": "ALTER TABLE returns DROP COLUMN days_logged",
    "an extra column": "ALTER TABLE observations ADD COLUMN note TEXT",
    "an extra table": "CREATE TABLE mine (x)",
    "a dropped table": "DROP TABLE snapshots",
    "broken proposal JSON": "UPDATE rounds SET proposal_json = '{not json' WHERE round_index = 1",
    "proposal JSON of the wrong shape": "UPDATE rounds SET proposal_json = '[1, 2]' WHERE round_index = 1",
    "a missing snapshot": "DELETE FROM snapshots WHERE round_index = 0",
    "a trigger": "CREATE TRIGGER t AFTER INSERT ON observations BEGIN DELETE FROM observations; END",
    "a view": "CREATE VIEW v AS SELECT * FROM returns",
    "text in a numeric column": "UPDATE observations SET reward = 'lots' WHERE rowid = 1",
    "a deleted assignment": "DELETE FROM assignments WHERE slot = 2",
    "a deleted observation": "DELETE FROM observations WHERE rowid = 3",
    "an edited schedule": "UPDATE study SET config_json = json_set(config_json, '$.schedule.batch_sizes[1]', 9)",
    "an edited event": "UPDATE events SET message = 'nothing happened' WHERE kind = 'propose'",
    "a deleted event": "DELETE FROM events WHERE kind = 'record'",
    "an inserted event": "INSERT INTO events (time, kind, round_index, message) VALUES ('2027', 'record', 9, 'x')",
    "an edited return": "UPDATE returns SET return_value = return_value + 100 WHERE slot = 0",
    "an edited stored log": "UPDATE sources SET content = CAST('x' AS BLOB)",
    "the schema version from the future": "UPDATE meta SET value = '99' WHERE key = 'schema_version'",
    "the BOTS markers removed": "DELETE FROM meta WHERE key = 'application'",
}


def damaged_files(tmp: Path, good: Path) -> dict[str, Path]:
    files = {}
    for i, (name, sql) in enumerate(DAMAGE_SQL.items()):
        p = tmp / f"damage{i}.db"
        shutil.copyfile(good, p)
        with sqlite3.connect(p) as c:
            c.executescript(sql + ";")
        files[name] = p
    data = good.read_bytes()
    raw = {"a page of garbage": data[:4096] + os.urandom(4096) + data[8192:], "garbage in the header":
           os.urandom(100) + data[100:], "truncated to half": data[: len(data) // 2], "truncated to 100 bytes": data[:100],
           "an empty file": b"", "a text file": b"hello\n" * 100, "a PNG": b"\x89PNG\r\n\x1a\n" + os.urandom(500)}
    for i, (name, content) in enumerate(raw.items()):
        p = tmp / f"raw{i}.db"
        p.write_bytes(content)
        files[name] = p
    other = tmp / "other.db"
    with sqlite3.connect(other) as c:
        c.execute("CREATE TABLE meta (key, value)")
    files["another program's SQLite file"] = other
    folder = tmp / "folder.db"
    folder.mkdir()
    files["a folder"] = folder
    files["a missing file"] = tmp / "nothing-here.db"
    return files


def attack_files(tmp: Path) -> list[dict]:
    good = make_study(tmp, "files", rounds_recorded=2)
    cases = []
    for name, path in damaged_files(tmp, good).items():
        for sub in SUBCOMMANDS:
            work = tmp / "sub"
            shutil.rmtree(work, ignore_errors=True)
            work.mkdir()
            before = fingerprint(path)
            code, out, err = call(["study", sub[0], "--db", str(path), *(a.format(tmp=work) for a in sub[1:])])
            changed = fingerprint(path) != before
            if isinstance(code, str) or "Traceback" in out + err:
                outcome = f"DEFECT {code}"
            elif changed:
                outcome = "DEFECT the damaged store was written to"
            elif code == 0:
                outcome = ("read worked, says NOT verified" if "NOT verified" in out + err else
                           "DEFECT worked without a warning")
            elif sub[0] == "verify" and code == 1:
                outcome = "verify: NOT verified, first broken link named"
            else:
                outcome = "refused, one message naming the file" if str(path) in err else "refused, file not named"
            cases.append({"case": f"{name} / {sub[0]}", "outcome": outcome})
    return cases


# ----------------------------------------------------------------------------- 6. determinism
def attack_determinism(tmp: Path) -> list[dict]:
    db = make_study(tmp, "det", rounds_recorded=2)
    storage.simulate_round(db)  # the pending round recorded: the next proposal is a GP / acquisition one
    outputs = {}
    for threads in ("1", "2", "4"):
        copy = tmp / f"det{threads}.db"
        shutil.copyfile(db, copy)
        env = {**os.environ, "OMP_NUM_THREADS": threads, "MKL_NUM_THREADS": threads, "OPENBLAS_NUM_THREADS": threads}
        subprocess.run(cli("study", "next", "--db", str(copy), "--out", str(tmp / f"det-out{threads}")), cwd=ROOT,
                       env=env, check=True, capture_output=True)
        outputs[threads] = (tmp / f"det-out{threads}" / "assignments.csv").read_bytes()
    cases = [{"case": "study next under 1, 2 and 4 threads",
              "outcome": "identical assignments.csv" if len(set(outputs.values())) == 1 else "DEFECT they differ"}]
    cfg_path = tmp / "det.toml"
    cfg_path.write_text(tomli_w.dumps({**BASE, "repetitions": 2}), encoding="utf-8")
    sums = []
    for workers in ("1", "2"):
        out = tmp / f"run{workers}"
        subprocess.run(cli("run", str(cfg_path), "--workers", workers, "--out", str(out)), cwd=ROOT, check=True,
                       capture_output=True)
        sums.append(json.loads((out / "summary.json").read_text())["study_average_return"])
    cases.append({"case": "bots run --workers 1 vs 2 (2 repetitions)",
                  "outcome": "identical summary" if sums[0] == sums[1] else f"DEFECT {sums}"})
    return cases


# ----------------------------------------------------------------------------- 7. planted links
def attack_links(tmp: Path) -> list[dict]:
    db = make_study(tmp, "links")
    precious = tmp / "precious.txt"
    cases = []
    for name, target, args in [
            ("next: a link at assignments.csv.tmp", "assignments.csv.tmp", ["next", "--out", "{d}"]),
            ("next: a link at prior.json", "prior.json", ["next", "--out", "{d}"]),
            ("next: a link at assignments.csv", "assignments.csv", ["next", "--out", "{d}"]),
            ("export: a link at rounds.csv", "rounds.csv", ["export", "--out", "{d}"]),
            ("export: a link at bundle/manifest.json", "bundle/manifest.json", ["export", "--out", "{d}"])]:
        precious.write_text("keep me")
        d = tmp / f"link{len(cases)}"
        (d / target).parent.mkdir(parents=True, exist_ok=True)
        (d / target).symlink_to(precious)
        code, out, err = call(["study", args[0], "--db", str(db), *(a.format(d=d) for a in args[1:])])
        kept = precious.read_text() == "keep me"
        outcome = ("DEFECT wrote through the link" if not kept else f"DEFECT {code}" if isinstance(code, str) else
                   "refused, the link's target untouched" if code else "written beside the link, its target untouched")
        cases.append({"case": name, "outcome": outcome})
    return cases


def _module_attack(module: str):
    """The ``attack(tmp)`` of a sibling module (``benchmarks/attack_*.py``), imported when its category runs."""

    def run(tmp: Path) -> list[dict]:
        import importlib

        sys.path.insert(0, str(ROOT / "benchmarks"))
        return importlib.import_module(module).attack(tmp)

    return run


CATEGORIES = {"configs": attack_configs, "decision logs": attack_logs, "kill -9 during writes": None,
              "concurrent writers": attack_concurrency, "damaged and hostile study files x 5 subcommands": attack_files,
              "determinism": attack_determinism, "planted links": attack_links,
              "sweeps": _module_attack("attack_sweeps"), "study-store inputs": _module_attack("attack_store_inputs"),
              "dashboard sessions": _module_attack("attack_app")}


def main_(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--kills", type=int, default=24)
    ap.add_argument("--only", nargs="*", help="categories to run (default all)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "store_attack.json")
    args = ap.parse_args(argv)
    report = {}
    with tempfile.TemporaryDirectory() as tmpdir:
        for name, fn in CATEGORIES.items():
            if args.only and not any(o in name for o in args.only):
                continue
            tmp = Path(tmpdir) / name.split(" ")[0]
            tmp.mkdir()
            t0 = time.perf_counter()
            cases = attack_kills(tmp, args.kills) if fn is None else fn(tmp)
            tally = Counter(c["outcome"] if not c["outcome"].startswith("refused at") else "refused at run time"
                            for c in cases)
            report[name] = {"cases": len(cases), "seconds": round(time.perf_counter() - t0, 1), "tally": dict(tally),
                            "defects": [c for c in cases if c["outcome"].startswith("DEFECT")], "all": cases}
            print(f"{name}: {len(cases)} cases in {report[name]['seconds']} s")
            for outcome, n in tally.most_common():
                print(f"  {n:4d}  {outcome}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1, default=str) + "\n")
    defects = sum(len(r["defects"]) for r in report.values())
    print(f"{sum(r['cases'] for r in report.values())} cases, {defects} defect(s); details in {args.out}")
    return 1 if defects else 0


if __name__ == "__main__":
    sys.exit(main_())
