"""Planning regret: is the design picked in the fitted world as good, in the true world, as the one picked there?

    python benchmarks/planning_regret.py [--logs 3] [--reps 4] [--workers 2] [--out benchmarks/results/planning_regret.json]

For each held-out world (two worlds of this script's own, not shipped and never used to tune the
fit) and each of ``--logs`` MRT logs of 50 participants over 50 days simulated in it, the log is
fitted (``calibration.fit.fit_log``) and every design of a grid of six - bots-budget, turbo-qei and
ts-update, each at R14 B10 and R4 B60 - is simulated ``--reps`` times in the fitted world; the
design with the best mean study-average return is the fitted world's pick. The same grid run in the
true world gives the true pick (``--reps`` x 2 repetitions, once per world). Both picks are scored
in the true world (its mean returns from that run); the ratio pick-in-fitted / pick-in-true is the
planning efficiency. Goal: >= 97% for every log.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bots_engine.calibration.fit import fit_log  # noqa: E402
from bots_engine.calibration.synthetic import simulate_mrt  # noqa: E402
from bots_engine.config import DynamicsConfig, StudyConfig  # noqa: E402
from bots_engine.simulation import run_repetitions  # noqa: E402

WORLDS = {
    "held-out A (stochastic uniform)": dict(habituation_decay=0.2, habituation_increment=0.08, generic_reward=70.0,
                                            tailored_reward=150.0, wrong_tailored_reward=20.0,
                                            baseline_steps=(5.0, 10.0), disengagement_decay=0.15,
                                            disengagement_increment=0.3, disengagement_threshold=0.85,
                                            variant="stochastic", stochastic_kind="uniform", stochastic_width=0.1,
                                            step_noise_sd=8.0),
    "held-out B (deterministic)": dict(habituation_decay=0.05, habituation_increment=0.12, generic_reward=90.0,
                                       tailored_reward=120.0, wrong_tailored_reward=10.0, baseline_steps=(20.0, 2.0),
                                       disengagement_decay=0.08, disengagement_increment=0.35,
                                       disengagement_threshold=0.95),
}
DESIGNS = [(m, s) for m in ("bots-budget", "turbo-qei", "ts-update") for s in ("R14B10", "R4B60")]


def design_returns(dynamics: DynamicsConfig, reps: int, workers: int, seed: int) -> dict[str, float]:
    base = StudyConfig.from_toml(ROOT / "presets" / "default.toml")
    out = {}
    for method, schedule in DESIGNS:
        cfg = base.with_overrides(seed=seed, dynamics=dynamics.model_dump(), optimiser={"method": method},
                                  schedule={"batch_sizes": schedule})
        res = run_repetitions(cfg, reps, workers=workers)
        out[f"{method} {schedule}"] = float(np.mean([r.metrics["study_average_return"] for r in res]))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--logs", type=int, default=3)
    ap.add_argument("--reps", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "planning_regret.json")
    args = ap.parse_args()
    t0 = time.perf_counter()
    report = {"designs": [f"{m} {s}" for m, s in DESIGNS], "logs_per_world": args.logs, "reps": args.reps,
              "worlds": {}}
    for w, (name, values) in enumerate(WORLDS.items()):
        truth = DynamicsConfig(**values)
        true_returns = design_returns(truth, 2 * args.reps, args.workers, seed=500 + w)
        true_pick = max(true_returns, key=true_returns.get)
        rows = []
        for k in range(args.logs):
            panel = simulate_mrt(truth, 50, 50, seed=9000 + 100 * w + k).panel
            family = DynamicsConfig(**{f: values[f] for f in ("variant", "stochastic_kind", "stochastic_width")
                                       if f in values})
            fitted = fit_log(panel, family, seed=k).dynamics
            fitted_returns = design_returns(fitted, args.reps, args.workers, seed=700 + 100 * w + k)
            pick = max(fitted_returns, key=fitted_returns.get)
            eff = true_returns[pick] / true_returns[true_pick]
            rows.append({"log": k, "fitted_pick": pick, "true_pick": true_pick, "efficiency": eff,
                         "fitted_world_returns": fitted_returns})
            print(f"{name} log {k}: fitted world picks {pick}, true world picks {true_pick}: {100 * eff:.1f}%",
                  flush=True)
        report["worlds"][name] = {"true_returns": true_returns, "true_pick": true_pick, "logs": rows,
                                  "min_efficiency": min(r["efficiency"] for r in rows),
                                  "goal_met": all(r["efficiency"] >= 0.97 for r in rows)}
    report["seconds"] = time.perf_counter() - t0
    report["goal_met"] = all(v["goal_met"] for v in report["worlds"].values())
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1), encoding="utf-8")
    print(f"goal (>= 97% in every log) {'met' if report['goal_met'] else 'NOT met'}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
