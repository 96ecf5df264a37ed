"""The paper's "no episode limit" experiment: deep-RL baselines and standard TS over many sequential episodes.

    python benchmarks/unlimited.py --episodes 1500 --reps 3 --out benchmarks/results/unlimited.json

Every method runs ``--episodes`` episodes one at a time (``bots run --method M --episodes N
--sequential``); the file records, per method, the mean learning curve (50-episode moving
average), the mean return of the last 20% of episodes, the first episode at which the moving
average reaches 1500 / 2500 / 3000, and the wall time per run.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from bots_engine.config import StudyConfig, episodes_schedule
from bots_engine.simulation import run_repetitions
from bots_engine.study.summary import MeanSE

WINDOW = 50


def first_reaching(curve: np.ndarray, level: float) -> int | None:
    hit = np.flatnonzero(curve >= level)
    return int(hit[0]) + WINDOW if hit.size else None


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=1500)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--methods", default="ts-fixed,ts-update,reinforce,ppo,dqn")
    ap.add_argument("--out", default="benchmarks/results/unlimited.json")
    args = ap.parse_args()
    out = Path(args.out)
    cells = json.loads(out.read_text()) if out.exists() else {}
    for method in args.methods.split(","):
        key = f"{method}|{args.episodes}"
        if key in cells:
            continue
        cfg = StudyConfig().with_overrides(optimiser={"method": method}, schedule=episodes_schedule(args.episodes, 1))
        t0 = time.perf_counter()
        results = run_repetitions(cfg, args.reps)
        wall = time.perf_counter() - t0
        returns = np.stack([r.returns for r in results])  # (reps, episodes)
        moving = np.stack([np.convolve(r, np.ones(WINDOW) / WINDOW, mode="valid") for r in returns]).mean(axis=0)
        late = returns[:, -args.episodes // 5:].mean(axis=1)
        cells[key] = {
            "method": method, "episodes": args.episodes, "reps": args.reps,
            "late_average_return": MeanSE.of(late).to_dict(),
            "recommended_return": float(np.mean([r.recommended_return for r in results])),
            "episodes_to_moving_average": {str(lv): first_reaching(moving, lv) for lv in (1500, 2500, 3000)},
            "moving_average_every_50": moving[::50].round(1).tolist(),
            "seconds_per_run": float(np.mean([r.wall_seconds for r in results])),
            "wall_seconds": wall,
        }
        out.write_text(json.dumps(cells, indent=1))
        c = cells[key]
        print(f"{method:10s} last 20%: {c['late_average_return']['mean']:7.1f} ± {c['late_average_return']['se']:5.1f}  "
              f"episodes to 1500/2500/3000: {c['episodes_to_moving_average']}  {c['seconds_per_run']:.0f} s/run", flush=True)


if __name__ == "__main__":
    main()
