"""The two strategies added with the strategy objects, against bots-budget and turbo-qei (a script, not a test).

    python benchmarks/strategy_quality.py [--reps 10] [--workers 2] [--out benchmarks/results/strategy_quality.json]
    python benchmarks/strategy_quality.py --methods turbo-pts   # rerun only these methods, merged into --out

1. *Selection*, on seeds of its own (study seed 1000, 4 repetitions; R14 B10, β+σa, prior updated):
   the setting each new strategy has - ``ucb_beta`` and ``explore_power`` of ``bots-ucb``, the trust
   region's centre of ``turbo-pts`` - is picked by its study-average return.
3. *Speed* (``--speed-only`` runs just this): at R14 B10 with the prior updated, each method's
   seconds per study in one process, the methods interleaved repetition by repetition (medians of
   3), as ratios to bots-budget - so load on the machine falls on all of them alike.
2. *Report*, on held-out seeds (study seed 0, ``--reps`` repetitions, never used in 1): every method
   x space (β, β+σa) x prior mode (fixed, update) x schedule (R14 B10, R4 B60) in the default
   scenario, all 140 participants; the study-average return's mean and standard error, the paired
   difference to bots-budget (common random numbers: the same MRT cohort and Sobol round per
   repetition), and the seconds per study - all in one run, so the times compare.

``--methods`` reruns 1 and 2 for the named methods only and merges them into the report in ``--out``:
the other methods' rows stay as stored, and a rerun method's paired difference is taken against the
stored bots-budget ``per_rep`` of the same cell (the same repetitions, so still paired) unless
bots-budget is rerun too. Its seconds per study then come from another run than the stored rows'.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bots_engine.config import StudyConfig  # noqa: E402
from bots_engine.simulation import run_repetitions, run_study  # noqa: E402

SELECTION_SEED, REPORT_SEED = 1000, 0
METHODS = ["bots-budget", "turbo-qei", "turbo-pts", "bots-ucb"]
CANDIDATES = {
    "bots-ucb": [{"budget_aware": {"ucb_beta": b, "explore_power": p}} for b in (0.5, 2.0, 8.0) for p in (1.0, 3.0)],
    "turbo-pts": [{"trust_region": {"center": c}} for c in ("best_observed", "best_posterior_mean")],
}


def config(method: str, space: str, prior: str, schedule: str, seed: int, optimiser: dict | None = None) -> StudyConfig:
    base = StudyConfig.from_toml(ROOT / "presets" / "default.toml")
    opt = {"method": method, **(optimiser or {})}
    return base.with_overrides(seed=seed, optimiser=opt, policy={"space": space, "prior_mode": prior},
                               schedule={"batch_sizes": schedule})


def returns(cfg: StudyConfig, reps: int, workers: int) -> tuple[list[float], float]:
    results = run_repetitions(cfg, reps, workers=workers)
    return [float(r.metrics["study_average_return"]) for r in results], float(np.mean([r.wall_seconds for r in results]))


def mean_se(x) -> tuple[float, float]:
    x = np.asarray(x, dtype=float)
    return float(x.mean()), float(x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else float("nan")


def speed(reps: int = 3, chosen: dict | None = None) -> dict:
    """Median seconds per study and the ratio to bots-budget, methods interleaved in this process.

    ``chosen``: each method's selected settings (the report's); missing ones as last selected.
    """
    import time

    chosen = {"bots-ucb": CANDIDATES["bots-ucb"][3], "turbo-pts": CANDIDATES["turbo-pts"][1], **(chosen or {})}
    out = {}
    for space in ("beta", "beta+sigma_a"):
        times: dict[str, list[float]] = {m: [] for m in ("bots-budget", "bots-ucb", "turbo-pts")}
        for rep in range(reps):
            for method in times:
                cfg = config(method, space, "update", "R14B10", REPORT_SEED, chosen.get(method))
                t0 = time.perf_counter()
                run_study(cfg, rep)
                times[method].append(time.perf_counter() - t0)
        med = {m: float(np.median(v)) for m, v in times.items()}
        out[space] = {m: {"median_s": round(v, 2), "ratio_to_budget": round(v / med["bots-budget"], 2)}
                      for m, v in med.items()}
        print(f"speed {space}: " + ", ".join(f"{m} {v['median_s']} s ({v['ratio_to_budget']}x)"
                                             for m, v in out[space].items()), flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=10)
    ap.add_argument("--selection-reps", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "strategy_quality.json")
    ap.add_argument("--speed-only", action="store_true", help="only the speed comparison, merged into --out")
    ap.add_argument("--methods", nargs="+", choices=METHODS, metavar="METHOD",
                    help=f"rerun only these methods ({', '.join(METHODS)}), merged into the report in --out")
    args = ap.parse_args(argv)
    stored = json.loads(args.out.read_text()) if args.out.is_file() else {}
    if args.speed_only:
        stored["speed"] = speed(chosen=stored.get("chosen"))
        args.out.write_text(json.dumps(stored, indent=1) + "\n")
        return 0
    methods = METHODS if args.methods is None else [m for m in METHODS if m in args.methods]
    if args.methods is None:
        report: dict = {"selection": {}, "chosen": {}, "cells": []}
    else:
        if not stored.get("cells"):
            raise SystemExit(f"--methods merges into a full report, and {args.out} has none: run without it first")
        report = {**stored, "selection": dict(stored.get("selection", {})), "chosen": dict(stored.get("chosen", {}))}
    for method, options in CANDIDATES.items():
        if method not in methods:
            continue
        scores = []
        for opt in options:
            vals, _ = returns(config(method, "beta+sigma_a", "update", "R14B10", SELECTION_SEED, opt), args.selection_reps,
                              args.workers)
            scores.append((float(np.mean(vals)), opt))
            print(f"select {method} {opt}: {np.mean(vals):,.1f}", flush=True)
        report["selection"][method] = [{"mean": m, "settings": o} for m, o in scores]
        report["chosen"][method] = max(scores, key=lambda s: s[0])[1]
    cells = []
    for schedule, space, prior in itertools.product(["R14B10", "R4B60"], ["beta", "beta+sigma_a"], ["fixed", "update"]):
        old = next((c for c in stored.get("cells", []) if (c["schedule"], c["space"], c["prior"]) == (schedule, space, prior)),
                   None)
        if args.methods is not None and old is None:
            raise SystemExit(f"{args.out} has no cell {schedule} {space} {prior} to merge into")
        cell = {"schedule": schedule, "space": space, "prior": prior,
                "methods": {} if args.methods is None else dict(old["methods"])}
        reference = None if args.methods is None else cell["methods"]["bots-budget"]["per_rep"]
        for method in METHODS:
            if method not in methods:
                continue
            vals, secs = returns(config(method, space, prior, schedule, REPORT_SEED, report["chosen"].get(method)),
                                 args.reps, args.workers)
            m, se = mean_se(vals)
            row = {"mean": m, "se": se, "per_rep": vals, "seconds_per_study": secs}
            if method == "bots-budget":
                reference = vals
            else:
                if reference is None or len(reference) != len(vals):
                    raise SystemExit(f"no bots-budget result of {len(vals)} repetitions to pair {method} with "
                                     f"({schedule} {space} {prior})")
                diff = np.asarray(vals) - np.asarray(reference)
                row["paired_diff_vs_budget"], row["paired_diff_se"] = mean_se(diff)
            cell["methods"][method] = row
            print(f"{schedule} {space:13s} {prior:6s} {method:12s} {m:8.1f} ± {se:5.1f}  {secs:5.1f} s/study", flush=True)
        cells.append(cell)
    report["cells"] = cells
    report["speed"] = speed(chosen=report["chosen"])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1) + "\n")
    print(f"written {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
