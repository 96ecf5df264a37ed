"""How long does a large decision log take to fit? (a script, not a test)

    python benchmarks/fit_large_log.py [--out benchmarks/results/fit_large_log.json]

Each case simulates an MRT over 50 days (``simulate_mrt``), writes it as the CSV a study app would
upload (without ``H`` and ``D``), then reads it (``read_log``), fits it (``fit_log``) and checks it
(``posterior_predictive``) in this process with BLAS threads 1: wall and CPU seconds of each step and
the process's peak RSS. The goal is the 100 x 50 one-core goal (10 s for 5,000 rows) scaled
linearly in the rows. Cases: about 100,000 rows (2,000 participants who rarely leave: the
stochastic-uniform world with a disengagement increment of 0.1), and two worlds where most
participants leave within two weeks (2,200 and 2,100 participants, about 30,000 rows) - the fit's
cost grows with participants x days, not with rows, so those are the hard case per row.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT))

from fit_recovery import ONE_CORE_GOAL_S, world  # noqa: E402

from bots_engine.calibration.checks import posterior_predictive, verdict  # noqa: E402
from bots_engine.calibration.data import read_log  # noqa: E402
from bots_engine.calibration.fit import fit_log  # noqa: E402
from bots_engine.calibration.synthetic import simulate_mrt  # noqa: E402
from bots_engine.config import DynamicsConfig, StudyConfig  # noqa: E402

CASES = (("stochastic-uniform", 2000, {"disengagement_increment": 0.1}), ("stochastic-beta", 2200, {}),
         ("heldout-beta", 2100, {}))


def one(name: str, participants: int, change: dict) -> dict:
    dynamics = DynamicsConfig.model_validate({**world(name).model_dump(), **change})
    data = simulate_mrt(dynamics, participants, 50, 77).to_csv(with_latent=False)
    config = StudyConfig().with_overrides(dynamics=dynamics.model_dump())
    c0, t0 = time.process_time(), time.perf_counter()
    panel, _ = read_log(data, config, "large.csv")
    t1 = time.perf_counter()
    fit = fit_log(panel, dynamics, seed=1)
    t2 = time.perf_counter()
    checks = posterior_predictive(fit)
    t3 = time.perf_counter()
    rows = panel.num_rows
    goal = ONE_CORE_GOAL_S * rows / 5000
    return {"world": name, "change": change, "participants": participants, "rows": rows,
            "csv_mb": round(len(data) / 2**20, 2), "read_s": round(t1 - t0, 1), "fit_s": round(t2 - t1, 1),
            "checks_s": round(t3 - t2, 1), "cpu_s": round(time.process_time() - c0, 1),
            "goal_fit_s": round(goal, 1), "fit_within_goal": (t2 - t1) <= goal,
            "peak_rss_mb_so_far": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024),
            # the leaving part searches a subsample of so large a log: its estimates against the truth
            "leaving": {n: {"true": getattr(dynamics, n), "estimate": round(e.estimate, 4), "lo95": round(e.lo95, 4),
                            "hi95": round(e.hi95, 4), "covered": bool(e.lo95 <= getattr(dynamics, n) <= e.hi95)}
                        for n, e in fit.estimates.items() if n.startswith("disengagement")},
            "verdict": verdict(checks),
            "load_average": [round(x, 2) for x in os.getloadavg()]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "fit_large_log.json"))
    args = ap.parse_args()
    results = []
    for case in CASES:
        results.append(one(*case))
        print(json.dumps(results[-1]), flush=True)
    Path(args.out).write_text(json.dumps({"command": " ".join(sys.argv), "cases": results}, indent=1))


if __name__ == "__main__":
    main()
