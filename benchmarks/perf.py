"""Speed benchmarks on this machine (a script, not a timed test).

    python benchmarks/perf.py [--studies 3] [--out benchmarks/results/perf.json]

1. one 60-participant × 50-day xTS cohort (simulation + sampling + posterior updates)
2. one BO round at 140 points, 7 dimensions (beta+sigma_a), batch 10: GP fit + TuRBO(qEI) proposal
3. whole studies, TuRBO(qEI) over beta, R14 B10 and R4 B60, one process, one after another

Reference (the paper's public implementation on this machine class): ~35 s per R14 B10 study,
~60 s per R4 B60 study, ~2.5 s of simulation and sampling per study. Targets: cohort < 50 ms;
whole study >= 10x faster at an equal or better study-average return.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from bots_engine.config import StudyConfig
from bots_engine.optimisation.acquisition import propose_batch
from bots_engine.optimisation.gp import fit_gp
from bots_engine.optimisation.space import make_space
from bots_engine.policy.thompson import GaussianPrior
from bots_engine.simulation import run_study
from bots_engine.study.episode import run_cohort


def bench_cohort(repeats: int = 30) -> dict:
    cfg = StudyConfig()
    rng = np.random.default_rng(0)
    prior = GaussianPrior.broad(4, cfg.num_features)
    beta = np.tile([0.0, -60.0, -50.0, -50.0], (60, 1))
    noise = np.full((60, 4), 25.0)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run_cohort(cfg.dynamics, 50, rng, prior=prior, beta=beta, noise_sd=noise)
        times.append(time.perf_counter() - t0)
    return {"median_ms": 1e3 * statistics.median(times), "min_ms": 1e3 * min(times), "target_ms": 50}


def bench_bo_round(repeats: int = 3) -> dict:
    cfg = StudyConfig().with_overrides(policy={"space": "beta+sigma_a"})
    space = make_space(cfg.policy)
    rng = np.random.default_rng(1)
    X = rng.random((140, space.dim))
    Y = 3000 - 1500 * ((X[:, :3] - 0.4) ** 2).sum(1) - 300 * ((X[:, 3:] - 0.5) ** 2).sum(1) + rng.normal(0, 150, 140)
    fit_gp(X[:10], Y[:10], cfg.optimiser.gp)  # warm-up
    fits, props = [], []
    for r in range(repeats):
        t0 = time.perf_counter()
        model = fit_gp(X, Y, cfg.optimiser.gp)
        t1 = time.perf_counter()
        region = (np.clip(X[np.argmax(Y)] - 0.4, 0, 1), np.clip(X[np.argmax(Y)] + 0.4, 0, 1))
        propose_batch("qei", model, X, Y, 10, cfg.optimiser, r, region, X[np.argmax(Y)])
        t2 = time.perf_counter()
        fits.append(t1 - t0)
        props.append(t2 - t1)
    return {"gp_fit_s": statistics.median(fits), "proposal_s": statistics.median(props),
            "total_s": statistics.median([a + b for a, b in zip(fits, props)])}


def bench_studies(schedule: str, studies: int, reference_s: float) -> dict:
    cfg = StudyConfig().with_overrides(schedule={"batch_sizes": schedule})
    walls, sims, avgs = [], [], []
    for rep in range(studies):
        res = run_study(cfg, rep)
        walls.append(res.wall_seconds)
        sims.append(sum(r.timings["simulate"] for r in res.rounds))
        avgs.append(res.metrics["study_average_return"])
    per = statistics.mean(walls)
    return {"schedule": schedule, "studies": studies, "seconds_per_study": per, "min_s": min(walls),
            "simulation_seconds_per_study": statistics.mean(sims), "study_average_return": statistics.mean(avgs),
            "reference_seconds": reference_s, "speedup": reference_s / per}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--studies", type=int, default=3)
    ap.add_argument("--out", default="benchmarks/results/perf.json")
    args = ap.parse_args()
    torch.set_num_threads(1)
    out = {"machine": f"{platform.processor() or platform.machine()}, torch threads 1",
           "cohort_60x50": bench_cohort(), "bo_round_140pts_7d_q10": bench_bo_round(),
           "study_R14B10": bench_studies("R14B10", args.studies, 35.0),
           "study_R4B60": bench_studies("R4B60", args.studies, 60.0)}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2))
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
