"""The same default study through the dashboard and through ``bots run`` (a script, not a timed test).

    python benchmarks/app_vs_cli.py [--rounds 3] [--out benchmarks/results/app_vs_cli.json]

Alternates, ``--rounds`` times: (1) ``bots run presets/default.toml`` (the design the dashboard opens on), one
repetition, one worker,
in a fresh process - the study's own time (``summary.json``'s ``wall_seconds``) and the whole
command (interpreter start and imports included); (2) the dashboard under Streamlit's AppTest: the
default design, Run clicked, until the background run has finished - the study (the same
``wall_seconds``) and the whole job (the study, the scoring, the honest interval and the two TS
reference runs the page draws). Goal: the dashboard's study within 1.3x the CLI's.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def cli_once(tmp: Path) -> dict:
    out = tmp / f"cli-{time.time_ns()}"
    t0 = time.perf_counter()
    # the dashboard opens on presets/default.toml (the measured best design), not on StudyConfig()'s defaults
    subprocess.run([sys.executable, "-m", "bots_engine.cli", "run", "presets/default.toml", "--reps", "1", "--workers",
                    "1", "--out", str(out)], cwd=ROOT, check=True, capture_output=True)
    command = time.perf_counter() - t0
    summary = json.loads((out / "summary.json").read_text())
    return {"study_s": summary["wall_seconds"], "command_s": command,
            "study_average_return": summary["study_average_return"]["mean"]}


def app_once(tmp: Path) -> dict:
    sys.path.insert(0, str(ROOT))
    from streamlit.testing.v1 import AppTest

    from app import jobs

    os.environ["BOTS_CACHE_DIR"] = str(tmp / "cache")
    os.environ["BOTS_STUDIES_DIR"] = str(tmp / "studies")
    at = AppTest.from_file(str(ROOT / "app" / "main.py"), default_timeout=300)
    at.run()
    t0 = time.perf_counter()
    at.button(key="btn.run").click().run()
    job = jobs.get(at.session_state["run"])
    job.join()
    total = time.perf_counter() - t0
    at.run()
    assert job.status == "finished", job.message
    result = job.result  # the StudyResult of repetition 0, received from the worker
    return {"study_s": result.wall_seconds, "job_s": total,
            "study_average_return": result.metrics["study_average_return"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--out", default="benchmarks/results/app_vs_cli.json")
    args = ap.parse_args()
    rows = {"cli": [], "app": []}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.rounds):
            rows["cli"].append(cli_once(Path(tmp)))
            rows["app"].append(app_once(Path(tmp)))
            print(f"round {k + 1}: cli study {rows['cli'][-1]['study_s']:.2f} s (command {rows['cli'][-1]['command_s']:.2f} s),"
                  f" app study {rows['app'][-1]['study_s']:.2f} s (job {rows['app'][-1]['job_s']:.2f} s)", flush=True)
    med = {k: sorted(r[key] for r in rows[k])[len(rows[k]) // 2] for k, key in (("cli", "study_s"), ("app", "study_s"))}
    report = {"rows": rows, "median_cli_study_s": med["cli"], "median_app_study_s": med["app"],
              "ratio_app_over_cli": med["app"] / med["cli"],
              "same_result": len({round(r["study_average_return"], 9) for r in rows["cli"] + rows["app"]}) == 1}
    print(f"median study: app {med['app']:.2f} s, cli {med['cli']:.2f} s, ratio {report['ratio_app_over_cli']:.2f} "
          f"(goal <= 1.3); same study-average return everywhere: {report['same_result']}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
