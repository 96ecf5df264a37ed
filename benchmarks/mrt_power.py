"""The MRT's primary analysis: simulated power of the WCLS proximal-effect test against the closed-form formula.

    python benchmarks/mrt_power.py [--reps 500] [--out benchmarks/results/mrt_power.json]

In a world where the formula's assumptions hold (no habituation: both habituation parameters 0,
so a message's effect is constant over the days; no disengagement: the increment 0, so everyone is
available every day; the MRT's constant randomisation probability 0.75 of a message; the
stochastic variant with step noise sd 30 around a baseline of 100 steps and gains of 3 steps),
``--reps`` MRTs at each of 20, 50 and 100 participants over 50 days are simulated and tested
(bots_engine.calibration.mrt_size.wcls, alpha 0.05); the simulated power, its Monte Carlo error
and the formula's power (Liao et al. 2016, from the standardised effect of one 2000-participant
MRT) are set side by side; the goal is agreement within 5 percentage points at each size. In the
default world (habituation, disengagement) the simulated power is reported and the formula is
marked not applicable.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bots_engine.calibration.mrt_size import size_curve  # noqa: E402
from bots_engine.config import StudyConfig  # noqa: E402

FLAT = dict(habituation_decay=0.0, habituation_increment=0.0, disengagement_increment=0.0, variant="stochastic",
            stochastic_width=0.0, step_noise_sd=30.0, baseline_steps=(100.0, 100.0), generic_reward=3.0,
            tailored_reward=3.0, wrong_tailored_reward=3.0)
SMALL_EFFECT_DEFAULT = dict(generic_reward=1.0, tailored_reward=2.0, variant="stochastic", step_noise_sd=30.0,
                            baseline_steps=(100.0, 100.0))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=500)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "mrt_power.json")
    args = ap.parse_args()
    out = {"reps": args.reps, "worlds": {}}
    for name, dyn in (("formula assumptions hold", FLAT), ("default dynamics, small gains", SMALL_EFFECT_DEFAULT)):
        cfg = StudyConfig().with_overrides(dynamics=dyn)
        t0 = time.perf_counter()
        res = size_curve(cfg, [20, 50, 100], reps=args.reps, seed=7, fit=False)
        rows = []
        for r in res["sizes"]:
            row = {"participants": r.participants, "power": r.power, "power_se": r.power_se, "formula": r.formula}
            if r.formula is not None:
                row["difference_pp"] = 100 * (r.power - r.formula)
                row["within_5pp"] = abs(row["difference_pp"]) <= 5.0
            rows.append(row)
            print(f"{name}: N={r.participants} simulated {r.power:.3f} ± {r.power_se:.3f}  formula "
                  + ("n/a" if r.formula is None else f"{r.formula:.3f} (diff {row['difference_pp']:+.1f} pp)"))
        out["worlds"][name] = {"dynamics": dyn, "effect": res["effect"], "residual_sd": res["residual_sd"],
                               "standardised_effect": res["standardised_effect"],
                               "formula_applies": res["formula_applies"],
                               "not_applicable_because": res["formula_not_applicable_because"], "sizes": rows,
                               "seconds": time.perf_counter() - t0}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1), encoding="utf-8")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
