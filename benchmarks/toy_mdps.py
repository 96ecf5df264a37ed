"""The toy-MDP demonstration at its defaults, all three MDPs: ``python benchmarks/toy_mdps.py``.

Writes ``benchmarks/results/toy_mdps.json`` (one ``bots mdp --json`` summary per MDP plus the
wall time) and prints a table.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from bots_engine.simulation.toy_mdp_demo import METHOD_NAMES, ToyDemoSettings, toy_mdp_demo


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--out", default="benchmarks/results/toy_mdps.json")
    args = ap.parse_args()
    out = {}
    for n in (1, 2, 3):
        t0 = time.perf_counter()
        summary = toy_mdp_demo(n, ToyDemoSettings(episodes=args.episodes, repetitions=args.reps)).summary()
        summary["wall_seconds"] = time.perf_counter() - t0
        out[str(n)] = summary
        cells = "  ".join(f"{m} {summary['methods'][m]['mean']:7.1f} ± {summary['methods'][m]['se']:4.1f} "
                          f"(episodes run {summary['methods'][m]['as_run_mean']:6.1f})" for m in METHOD_NAMES)
        print(f"MDP{n} optimal {summary['optimal']:6.1f}  {cells}  {summary['wall_seconds']:.0f} s", flush=True)
    Path(args.out).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
