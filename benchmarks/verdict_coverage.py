"""Is the verdict's interval honest, and is its repetitions-needed estimate right? Checked against 400 repetitions.

    bots sweep benchmarks/sweeps/verdict_coverage.toml --out runs/verdict-coverage --workers 2   # ~35 min on 2 cores
    python benchmarks/verdict_coverage.py runs/verdict-coverage [--out benchmarks/results/verdict_coverage.json]

For every design × scenario of the sweep (two designs × two scenarios, 400 repetitions each, paired
with TS(Update) by common random numbers) the paired differences d_0..d_399 are read from the
sweep folder. The *truth* is their mean over all 400 repetitions.

* **Coverage.** The repetitions are cut, in order, into 40 disjoint subsamples of 10 (0-9, 10-19, ...);
  the verdict's 95% interval (Student's t, 9 degrees of freedom) of each is checked for covering the
  truth. Goal: 90-98% in every cell. The Monte Carlo error of a coverage from 40 subsamples is
  sqrt(p (1 - p) / 40), about 3.4 points at 95%: 40 of 40 happens with probability 0.95^40 = 13%
  even for an exact interval. So the same interval is also applied to 4,000 random 10-subsets of
  the 400 (overlapping): a precise estimate of each cell's coverage (error about 0.35 points).
* **Repetitions needed.** For target half-widths ``w`` that the full data say need about 20 and 40
  repetitions (``w = 1.96 sd / sqrt(n)`` with the 400-repetition sd), and for the verdict's default
  (2% of TS(Update)'s mean return) where it needs at most 400, the *observed requirement* is the
  least ``n`` for which 95% of 4,000 means of ``n`` repetitions resampled from the 400 lie within
  ± w of the truth. Each 10-repetition subsample's estimate (:func:`reps_for_half_width` of its own
  sd) is compared with it. Goal: the median estimate within a factor 1.5 of the requirement; the
  share of single subsamples within 1.5 is reported too (one 10-repetition sd is itself uncertain:
  its square varies by a factor of about 2 either way).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
from scipy import stats

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bots_engine.export.verdict import DEFAULT_RELATIVE_WIDTH, Verdict, reps_for_half_width  # noqa: E402
from bots_engine.provenance import versions  # noqa: E402
from bots_engine.sweeps.analysis import paired_values, tasks_table  # noqa: E402
from bots_engine.sweeps.report import load_sweep  # noqa: E402

SUBSAMPLE, SUBSAMPLES, RESAMPLES = 10, 40, 4000


def observed_requirement(d: np.ndarray, width: float, rng: np.random.Generator, n_max: int = 400) -> int | None:
    """Least n with 95% of resampled n-repetition means within ± width of the full mean (None above n_max)."""
    truth = d.mean()
    lo, hi = 2, n_max
    ok = lambda n: np.mean(np.abs(rng.choice(d, size=(RESAMPLES, n)).mean(axis=1) - truth) <= width) >= 0.95  # noqa: E731
    if not ok(hi):
        return None
    while lo < hi:  # the share grows with n (up to resampling noise): bisection
        mid = (lo + hi) // 2
        if ok(mid):
            hi = mid
        else:
            lo = mid + 1
    return lo


def cell(d: np.ndarray, ref_mean: float, rng: np.random.Generator) -> dict:
    truth, sd = float(d.mean()), float(d.std(ddof=1))
    subs = [d[k * SUBSAMPLE:(k + 1) * SUBSAMPLE] for k in range(SUBSAMPLES)]
    verdicts = [Verdict("design", "TS(Update)", tuple(s), ref_mean) for s in subs]
    covered = [v.interval[0] <= truth <= v.interval[1] for v in verdicts]  # type: ignore[index]
    p = float(np.mean(covered))
    targets = {f"needs ~{n} (w = {1.96 * sd / math.sqrt(n):.1f})": 1.96 * sd / math.sqrt(n) for n in (20, 40)}
    default = DEFAULT_RELATIVE_WIDTH * abs(ref_mean)
    targets[f"default 2% of TS(Update) (w = {default:.1f})"] = default
    needs = {}
    for name, w in targets.items():
        required = observed_requirement(d, w, rng)
        estimates = [reps_for_half_width(float(s.std(ddof=1)), w) for s in subs]
        med = float(np.median(estimates))
        needs[name] = {"half_width": w, "observed_requirement": required, "median_estimate": med,
                       "estimate_quartiles": [float(np.quantile(estimates, 0.25)), float(np.quantile(estimates, 0.75))],
                       "ratio": None if required is None else med / required,
                       "share_within_1.5": None if required is None else
                       float(np.mean([1 / 1.5 <= e / required <= 1.5 for e in estimates])),
                       "goal_met": None if required is None else bool(1 / 1.5 <= med / required <= 1.5)}
    # the same interval on 4,000 random 10-subsets: the cell's coverage with a small Monte Carlo error (the
    # subsets overlap, so this is a precise estimate of the coverage, not 4,000 independent checks)
    idx = np.array([rng.choice(d.size, size=SUBSAMPLE, replace=False) for _ in range(RESAMPLES)])
    sub = d[idx]
    half = float(stats.t.ppf(0.975, SUBSAMPLE - 1)) * sub.std(axis=1, ddof=1) / math.sqrt(SUBSAMPLE)
    random_cov = float(np.mean(np.abs(sub.mean(axis=1) - truth) <= half))
    return {"reps": int(d.size), "truth_gain": truth, "sd": sd, "skewness": float(stats.skew(d)),
            "excess_kurtosis": float(stats.kurtosis(d)), "coverage": p,
            "coverage_mc_se": math.sqrt(p * (1 - p) / SUBSAMPLES), "coverage_goal_met": bool(0.90 <= p <= 0.98),
            "chance_of_this_many_under_95": float(stats.binom.pmf(int(round(p * SUBSAMPLES)), SUBSAMPLES, 0.95)),
            "random_subset_coverage": random_cov,
            "random_subset_coverage_mc_se": math.sqrt(random_cov * (1 - random_cov) / RESAMPLES),
            "median_half_width_10": float(np.median([v.half_width for v in verdicts])),
            "p_gain_above_0_median": float(np.median([v.p_above_margin for v in verdicts])),
            "reps_needed": needs}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folder")
    ap.add_argument("--out", default="benchmarks/results/verdict_coverage.json")
    args = ap.parse_args()
    t0 = time.perf_counter()
    sweep, rows = load_sweep(args.folder)
    tasks = tasks_table(sweep, rows)
    done = tasks[tasks["status"] == "done"]
    rng = np.random.default_rng(20261216)
    cells = {}
    for design in dict.fromkeys(done["design"]):
        for scenario in dict.fromkeys(done["scenario"]):
            for method, space in dict.fromkeys(zip(done["method"], done["space"])):
                if method == sweep.spec.reference:
                    continue
                mine, ref = paired_values(done, design, scenario, method, space, sweep.spec.reference)
                if len(mine) < SUBSAMPLE * SUBSAMPLES:
                    print(f"{design} / {scenario}: only {len(mine)} paired repetitions; skipped", file=sys.stderr)
                    continue
                d = (mine - ref).to_numpy(dtype=float)
                res = cell(d, float(ref.mean()), rng)
                key = f"{design} | {scenario} | {method}, {space}"
                cells[key] = res
                print(f"{key}: gain {res['truth_gain']:+,.1f} (sd {res['sd']:,.1f}, skewness {res['skewness']:.2f}, "
                      f"excess kurtosis {res['excess_kurtosis']:.1f}); coverage of 40 x 10 {res['coverage']:.0%} ± "
                      f"{res['coverage_mc_se']:.0%} (P(exactly this) at 95%: {res['chance_of_this_many_under_95']:.0%}); "
                      f"of 4,000 random 10-subsets {res['random_subset_coverage']:.1%} ± "
                      f"{res['random_subset_coverage_mc_se']:.1%}")
                for name, r in res["reps_needed"].items():
                    print(f"    {name}: observed requirement {r['observed_requirement']}, median estimate "
                          f"{r['median_estimate']:.0f} (quartiles {r['estimate_quartiles'][0]:.0f}-"
                          f"{r['estimate_quartiles'][1]:.0f}), single subsamples within 1.5x: {r['share_within_1.5']}")
    all_cov = [c["coverage"] for c in cells.values()]
    pooled = float(np.mean(all_cov)) if all_cov else float("nan")
    report = {"sweep": str(args.folder), "subsample": SUBSAMPLE, "subsamples": SUBSAMPLES, "resamples": RESAMPLES,
              "cells": cells, "pooled_coverage": pooled,
              "pooled_coverage_mc_se": math.sqrt(pooled * (1 - pooled) / (SUBSAMPLES * max(1, len(cells)))),
              "goals": {"coverage 90-98% in every cell": all(c["coverage_goal_met"] for c in cells.values()),
                        "random-subset coverage 90-98% in every cell": all(
                            0.90 <= c["random_subset_coverage"] <= 0.98 for c in cells.values()),
                        "median estimate within 1.5x for every target": all(
                            r["goal_met"] for c in cells.values() for r in c["reps_needed"].values()
                            if r["goal_met"] is not None)},
              "seconds": time.perf_counter() - t0, "versions": versions()}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=1), encoding="utf-8")
    print(f"pooled coverage {pooled:.1%} ± {report['pooled_coverage_mc_se']:.1%}; goals: {report['goals']}; "
          f"wrote {args.out}")


if __name__ == "__main__":
    main()
