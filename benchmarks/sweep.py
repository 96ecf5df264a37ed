"""Sweep benchmarks on this machine (a script, not a timed test).

    python benchmarks/sweep.py presets/sweeps/figure1.toml --workers 1,2 [--out benchmarks/results/sweep_figure1.json]
    python benchmarks/sweep.py presets/sweeps/robustness.toml --workers 2 --keep runs/robustness \\
        --report docs/robustness-report.html

For each worker count the whole sweep runs from an empty folder on a LocalCluster (processes, one
thread each): the wall time (cluster start included), the tasks' own time summed, the scheduling
overhead ``1 - task time / (wall x workers)``, and each worker's peak memory. With ``--keep`` the
last run's folder is kept (and ``--report`` writes its report there).
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

from bots_engine.provenance import versions
from bots_engine.sweeps.report import write_report
from bots_engine.sweeps.runner import run_sweep
from bots_engine.sweeps.spec import read_sweep
from bots_engine.sweeps.store import open_results


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("sweep")
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--out", default=None)
    ap.add_argument("--keep", default=None, help="keep the last run's sweep folder here")
    ap.add_argument("--report", default=None, help="write the kept folder's report to this HTML file")
    args = ap.parse_args()
    sweep = read_sweep(args.sweep)
    report = {"sweep": args.sweep, "tasks": len(sweep.tasks), "versions": versions(), "runs": []}
    counts = [int(w) for w in args.workers.split(",")]
    for k, workers in enumerate(counts):
        last = k == len(counts) - 1
        folder = Path(args.keep) if (last and args.keep) else Path(tempfile.mkdtemp(prefix="bots-sweep-"))
        if folder.exists() and (folder / "results.sqlite").exists():
            shutil.rmtree(folder)
        t0 = time.perf_counter()

        def progress(p, t0=t0, workers=workers) -> None:
            if p.done % max(1, p.total // 20) == 0 or p.done == p.total:
                print(f"  {workers} worker(s): {p.done}/{p.total} tasks, {time.perf_counter() - t0:,.0f} s", flush=True)

        out = run_sweep(sweep, folder, workers=workers, on_progress=progress)
        with open_results(folder) as res:
            timings = res.timings().values()
        per_worker: dict[str, float] = {}
        for t in timings:
            per_worker[t["worker"]] = max(per_worker.get(t["worker"], 0.0), t["peak_memory_mb"] or 0.0)
        run = {"workers": out.workers, "wall_s": out.seconds, "task_s": out.task_seconds,
               "overhead": 1.0 - out.task_seconds / (out.seconds * out.workers), "failed": out.failed,
               "peak_memory_mb_per_worker": sorted(per_worker.values())}
        report["runs"].append(run)
        print(f"{workers} worker(s): {out.ran} tasks in {out.seconds:,.1f} s (tasks' own time {out.task_seconds:,.1f} s, "
              f"overhead {run['overhead']:.1%}); peak memory per worker {[round(v) for v in per_worker.values()]} MB",
              flush=True)
        if not (last and args.keep):
            shutil.rmtree(folder, ignore_errors=True)
    if len(report["runs"]) > 1:
        base = report["runs"][0]
        for r in report["runs"][1:]:
            r["speedup_vs_first"] = base["wall_s"] / r["wall_s"]
            print(f"speed-up of {r['workers']} workers over {base['workers']}: {r['speedup_vs_first']:.2f}x")
    if args.report and args.keep:
        html, csv = write_report(args.keep, args.report)
        print(f"wrote {html} and {csv}")
    out_path = Path(args.out or f"benchmarks/results/sweep_{sweep.spec.name}.json")
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
