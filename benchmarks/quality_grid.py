"""Quality figures: study-average return (mean ± SE over repetitions) for schedules × methods × spaces.

    python benchmarks/quality_grid.py --reps 10 --out benchmarks/results/quality_grid.json

Defaults: the seven Figure-1 schedules, methods bo-qei and turbo-qei, the three spaces, plus the
ts-fixed / ts-update baselines once per schedule. Results are appended to the JSON file as each
cell finishes (re-running skips cells already there), and a markdown table is printed at the end.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from bots_engine.config import StudyConfig
from bots_engine.environment.oracle import optimal_return
from bots_engine.simulation import run_repetitions
from bots_engine.study.summary import summarise

SCHEDULES = ["R4B60", "R8B20", "R14B10", "R26B5", "R32B4", "R62B2", "R122B1"]


def cell_key(method: str, space: str, schedule: str, extra: str = "") -> str:
    return f"{method}|{space}|{schedule}{'|' + extra if extra else ''}"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=10)
    ap.add_argument("--schedules", default=",".join(SCHEDULES))
    ap.add_argument("--methods", default="bo-qei,turbo-qei")
    ap.add_argument("--spaces", default="beta,beta+sigma,beta+sigma_a")
    ap.add_argument("--baselines", default="ts-fixed,ts-update")
    ap.add_argument("--override", default="{}", help="JSON overrides of the config, e.g. optimiser settings")
    ap.add_argument("--tag", default="", help="label stored with the cells (for variants)")
    ap.add_argument("--out", default="benchmarks/results/quality_grid.json")
    args = ap.parse_args()
    out = Path(args.out)
    cells = json.loads(out.read_text()) if out.exists() else {}
    base = StudyConfig().with_overrides(**json.loads(args.override))
    jobs = []
    for sched in args.schedules.split(","):
        for m in [b for b in args.baselines.split(",") if b]:
            jobs.append((m, "beta", sched))
        for m in args.methods.split(","):
            for sp in args.spaces.split(","):
                jobs.append((m, sp, sched))
    for method, space, sched in jobs:
        key = cell_key(method, space, sched, args.tag)
        if key in cells:
            continue
        cfg = base.with_overrides(optimiser={"method": method}, policy={"space": space},
                                  schedule={"batch_sizes": sched})
        t0 = time.perf_counter()
        results = run_repetitions(cfg, args.reps)
        s = summarise(cfg, results, time.perf_counter() - t0).to_dict()
        cells[key] = {k: s[k] for k in ("method", "space", "schedule", "reps", "study_average_return",
                                        "post_mrt_average_return", "late_average_return", "final_round_return",
                                        "recommended_return",
                                        "disengagement_rate", "wall_seconds", "seconds_per_study")}
        cells[key]["tag"] = args.tag
        out.write_text(json.dumps(cells, indent=1))
        sa = s["study_average_return"]
        print(f"{key:40s} {sa['mean']:7.1f} ± {sa['se']:5.1f}  (post-MRT {s['post_mrt_average_return']['mean']:7.1f}, "
              f"{s['seconds_per_study']:.1f} s/study)", flush=True)
    print(f"\noptimal return (ceiling): {optimal_return(base.dynamics, base.schedule.episode_length):.1f}")
    print(markdown_table(cells, args.tag))


def markdown_table(cells: dict, tag: str = "") -> str:
    rows = sorted({(c["method"], c["space"]) for c in cells.values() if c.get("tag", "") == tag})
    scheds = [s for s in SCHEDULES if any(c["schedule"] == s for c in cells.values())]
    lines = ["| method | space | " + " | ".join(scheds) + " |", "|---|---|" + "---|" * len(scheds)]
    for m, sp in rows:
        vals = []
        for s in scheds:
            c = cells.get(cell_key(m, sp, s, tag))
            vals.append(f"{c['study_average_return']['mean']:.0f} ± {c['study_average_return']['se']:.0f}" if c else "")
        lines.append(f"| {m} | {sp} | " + " | ".join(vals) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
