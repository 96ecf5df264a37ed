"""Coverage of the interval reported at a recommendation (a script, not a timed test).

    python benchmarks/gp_interval.py [--studies 60] [--schedules R4B10,R6B10,R14B10] [--fresh 1000]

For each simulated study (default dynamics, TuRBO(qEI) over beta; seeds 2000.. so as not to reuse
the seeds the method was chosen on): the recommendation right after the Sobol round (what
``bots study status`` shows then) and after the last round; at each, the true mean return of the
recommended parameters is measured on ``--fresh`` fresh simulated participants, and we count how
often (a) the reported 95% interval (``Study.recommendation_interval``) and (b) the methods' own GP
band (mean ± 1.96 sd) cover it. Cheap acquisition settings keep a study near a second; the point
recommended and the interval do not depend on them beyond the data they produce.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from bots_engine.config import StudyConfig
from bots_engine.simulation.parallel import map_in_processes
from bots_engine.study.core import Study, round_seed
from bots_engine.study.episode import run_cohort
from bots_engine.study.simulated import simulated_rounds

CHEAP = dict(mc_samples=64, num_restarts=2, raw_samples=64, max_iterations=30)


def _check(study: Study, fresh: int) -> dict:
    rec = study.recommend()
    iv = study.recommendation_interval(rec)
    cfg = study.config
    rng = np.random.default_rng(round_seed(cfg.seed, 0, 7_000_000 + study.round_index, 1))
    returns = run_cohort(cfg.dynamics, cfg.schedule.episode_length, rng, prior=rec.prior,
                         beta=np.repeat(rec.beta[None], fresh, 0), noise_sd=np.repeat(rec.noise_sd[None], fresh, 0),
                         probability_nodes=cfg.policy.probability_nodes).returns
    truth = float(returns.mean())
    return {"points": int(study.X.shape[0]), "truth": truth, "truth_se": float(returns.std(ddof=1) / np.sqrt(fresh)),
            "covered": bool(iv.lower <= truth <= iv.upper), "half_width": (iv.upper - iv.lower) / 2,
            "bias": iv.estimate - truth, "new_covered": float(np.mean((returns >= iv.new_lower) & (returns <= iv.new_upper))),
            "band_covered": bool(abs(rec.gp_mean - truth) <= 1.96 * rec.gp_sd), "band_half_width": 1.96 * rec.gp_sd}


def one_study(args: tuple[str, int, int]) -> dict:
    schedule, seed, fresh = args
    cfg = StudyConfig().with_overrides(schedule={"batch_sizes": schedule}, optimiser=CHEAP, seed=seed)
    study = Study(cfg)
    out = {"schedule": schedule, "seed": seed}
    t0 = time.perf_counter()
    for _ in simulated_rounds(study):
        if study.round_index == 2:  # after the MRT and the Sobol round
            out["sobol"] = _check(study, fresh)
    out["end"] = _check(study, fresh)
    out["seconds"] = time.perf_counter() - t0
    return out


def _rate(rows: list[dict], stage: str, key: str) -> dict:
    v = np.array([r[stage][key] for r in rows], dtype=float)
    return {"mean": float(v.mean()), "se": float(np.sqrt(v.mean() * (1 - v.mean()) / v.size)) if key.endswith("covered")
            else float(v.std(ddof=1) / np.sqrt(v.size)), "n": int(v.size)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--studies", type=int, default=60)
    ap.add_argument("--schedules", default="R4B10,R6B10,R14B10")
    ap.add_argument("--fresh", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--out", default="benchmarks/results/gp_interval.json")
    args = ap.parse_args()
    report = {}
    for schedule in args.schedules.split(","):
        t0 = time.perf_counter()
        rows = map_in_processes(one_study, [(schedule, 2000 + k, args.fresh) for k in range(args.studies)],
                                args.workers)
        cell = {"studies": len(rows), "seconds": time.perf_counter() - t0}
        for stage in ("sobol", "end"):
            cell[stage] = {k: _rate(rows, stage, k) for k in ("covered", "half_width", "bias", "new_covered",
                                                               "band_covered", "band_half_width", "points")}
        report[schedule] = cell
        for stage in ("sobol", "end"):
            c = cell[stage]
            print(f"{schedule:>7} {stage:>5} ({c['points']['mean']:.0f} points): reported interval covers "
                  f"{c['covered']['mean']:.1%} ± {c['covered']['se']:.1%} (half-width {c['half_width']['mean']:.0f}, "
                  f"bias {c['bias']['mean']:+.0f}); new participant {c['new_covered']['mean']:.1%}; GP band covers "
                  f"{c['band_covered']['mean']:.1%} (half-width {c['band_half_width']['mean']:.0f})", flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
