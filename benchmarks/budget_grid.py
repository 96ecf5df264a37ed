"""Issue 10's figures: the budget-aware method against TuRBO(qEI) and BO(qEI), with the class ceilings.

    python benchmarks/budget_grid.py benchmarks/sweeps/budget_selection.toml --out runs/budget-selection
    python benchmarks/budget_grid.py benchmarks/sweeps/budget_quality.toml --out runs/budget-quality \\
        --json benchmarks/results/budget_quality.json

Runs (or resumes) the sweep on a local Dask cluster, then prints one markdown table per prior mode:
study-average return (all participants, mean ± SE over repetitions) per method × space ×
schedule, the paired gain of every method over ``turbo-qei`` at the same design point (the sweep's
reference), and - for the fixed prior - the class ceiling of each space (``bots ceiling``) with
the share of it that the participants after the Sobol round reach. The design names of the sweep
files are ``"<schedule> <prior mode> [<variant>]"``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from bots_engine.simulation.cache import cached_class_ceiling
from bots_engine.study.summary import MeanSE
from bots_engine.sweeps.analysis import summary_table
from bots_engine.sweeps.runner import run_sweep
from bots_engine.sweeps.spec import read_sweep
from bots_engine.sweeps.store import open_results

SCHEDULES = ["R4B60", "R8B20", "R14B10", "R26B5", "R32B4", "R62B2", "R122B1"]


def bo_share(sweep, rows: dict, design: str, scenario: str, method: str, space: str, ceiling: float) -> float:
    """Mean return of the participants after the Sobol round, over the class ceiling (mean over repetitions)."""
    vals = []
    for t in sweep.tasks:
        if (t.design, t.scenario, t.method, t.space) != (design, scenario, method, space):
            continue
        row = rows.get(t.key)
        if row is None or row["status"] != "done":
            continue
        sizes = t.config.schedule.round_sizes
        per_round = np.asarray(row["per_round"], dtype=float)
        vals.append(float(np.dot(per_round[2:], sizes[2:]) / sum(sizes[2:])))
    return float(np.mean(vals)) / ceiling if vals else float("nan")


class _NO_CEILING:  # noqa: N801 - a stand-in with the fields the table reads
    value = se = float("nan")
    per_draw = ()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("sweep")
    ap.add_argument("--out", required=True, help="the sweep folder (resumed if it exists)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default=None, help="write the table as JSON here")
    ap.add_argument("--no-run", action="store_true", help="only tabulate what is there")
    ap.add_argument("--no-ceilings", action="store_true", help="leave the class ceilings out (they take ~2 min each)")
    ap.add_argument("--engine", default=None, help="the engine fingerprint the sweep ran with (to tabulate results "
                                                   "after the engine's sources changed)")
    args = ap.parse_args()
    if args.engine:
        from unittest import mock

        import bots_engine.sweeps.spec as spec

        mock.patch.object(spec, "engine_fingerprint", lambda: args.engine).start()
    sweep = read_sweep(args.sweep)
    if not args.no_run:
        run_sweep(sweep, args.out, workers=args.workers)
    with open_results(args.out) as res:
        rows = res.rows()
    table = summary_table(sweep, rows)
    table = table[table["method"] != "ts-update"].copy()
    parts = table["design"].str.split(" ", n=2, expand=True)
    table["schedule"], table["prior"] = parts[0], parts[1]
    table["variant"] = parts[2] if parts.shape[1] > 2 else None
    ceilings = {}
    for _, r in table.drop_duplicates(["scenario", "space"]).iterrows():
        task = next(t for t in sweep.tasks if t.scenario == r["scenario"] and t.space == r["space"]
                    and t.method == r["method"])
        ceilings[(r["scenario"], r["space"])] = (_NO_CEILING if args.no_ceilings else
                                                 cached_class_ceiling(task.config))
    table["class_ceiling"] = [ceilings[(s, sp)].value for s, sp in zip(table["scenario"], table["space"])]
    table["class_ceiling_se"] = [ceilings[(s, sp)].se for s, sp in zip(table["scenario"], table["space"])]
    table["bo_share_of_class_ceiling"] = [
        bo_share(sweep, rows, r["design"], r["scenario"], r["method"], r["space"], r["class_ceiling"])
        for _, r in table.iterrows()]
    cols = ["scenario", "schedule", "prior", "variant", "method", "space", "reps_done", "study_average_return",
            "study_average_return_se", "gain_over_reference", "gain_se", "win_share", "class_ceiling",
            "class_ceiling_se", "bo_share_of_class_ceiling"]
    table = table[cols]
    if args.json:
        Path(args.json).write_text(table.to_json(orient="records", indent=1) + "\n")
    for (scenario, prior, variant), group in table.groupby(["scenario", "prior", "variant"], dropna=False, sort=False):
        title = f"{scenario}, prior {prior}" + (f", variant {variant}" if isinstance(variant, str) else "")
        print(f"\n### {title}\n")
        scheds = [s for s in SCHEDULES if s in set(group["schedule"])]
        print("| method | space | " + " | ".join(scheds) + " | share of class ceiling (BO rounds) |")
        print("|---|---|" + "---|" * (len(scheds) + 1))
        for (method, space), g in group.groupby(["method", "space"], sort=False):
            by = g.set_index("schedule")
            cells = []
            for s in scheds:
                r = by.loc[s]
                cell = f"{r['study_average_return']:.0f} ± {r['study_average_return_se']:.0f}"
                if method != "turbo-qei" and r["gain_se"] == r["gain_se"]:
                    cell += f" ({r['gain_over_reference']:+.0f} ± {r['gain_se']:.0f})"
                cells.append(cell)
            share = ", ".join(f"{by.loc[s, 'bo_share_of_class_ceiling']:.0%}" for s in scheds)
            print(f"| {method} | {space} | " + " | ".join(cells) + f" | {share} |")
        for space in group["space"].unique() if not args.no_ceilings else []:
            c = ceilings[(scenario, space)]
            print(f"\nclass ceiling {space}: {c.value:.0f} ± {c.se:.0f} (per MRT draw "
                  + ", ".join(f"{v:.0f}" for v in c.per_draw) + ")")
    gains = table[(table["method"] == "bots-budget") & table["gain_over_reference"].notna()]
    if len(gains):
        worst = gains.loc[(gains["gain_over_reference"] / gains["gain_se"]).idxmin()]
        print(f"\nbots-budget vs turbo-qei: mean paired gain {MeanSE.of(gains['gain_over_reference'].tolist()).format()} "
              f"over {len(gains)} cells; worst {worst['gain_over_reference']:+.0f} ± {worst['gain_se']:.0f} "
              f"({worst['scenario']} {worst['schedule']} {worst['prior']} {worst['space']})")


if __name__ == "__main__":
    main()
