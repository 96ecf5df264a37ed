"""Does the calibration fit (bots_engine.calibration) recover the worlds it is fitted to? (a script, not a test)

    python benchmarks/fit_recovery.py [--reps 50] [--goal-reps 100] [--workers 2] [--ppc-all-sizes]
        [--raw /tmp/fit_recovery_raw.jsonl] [--out benchmarks/results/fit_recovery.json]
    python benchmarks/fit_recovery.py --from-raw /tmp/fit_recovery_raw.jsonl [same options]   # re-summarise only
    python benchmarks/fit_recovery.py --recheck-one-core     # time the one-core fits again, into the existing --out

What it measures, on simulated micro-randomised trials (every action uniform, ``simulate_mrt``), each
fitted with the model family of the world that made it (its variant and noise kind known):

1. **Recovery** in shipped scenarios (default, fast-habituation, stochastic-uniform,
   stochastic-beta, then high-disengagement unless ``--no-extra``) at MRT sizes 10, 20, 50 and 100
   participants over 50 days, ``--reps`` MRTs per cell with distinct seeds. Per parameter: bias
   (mean of estimate - truth, with its Monte Carlo standard error), median absolute relative error
   ``|est - true| / |true|`` (where the truth is 0: the median absolute error, labelled so), the
   share of fits in which it is identified, and the coverage of the 95% interval among the
   identified fits with its MC standard error ``sqrt(p (1 - p) / n)``. Parameters a fit reports as
   fixed (the step-noise sd of a deterministic world) are left out. Per cell: median seconds per
   fit (untraced fits), the peak of traced allocations of one fit (``tracemalloc``, Python and
   numpy; one fit per cell is run traced, since tracing slows a fit about fivefold) and the
   worker's peak RSS (an upper bound that includes the interpreter). Separately: one 100 x 50 fit
   on one core (this process, BLAS threads 1), median of three, in the stochastic-uniform,
   stochastic-beta and default worlds: wall and process CPU seconds (the goal is read on the CPU
   seconds of the slowest world, since a shared machine's wall clock counts other work too). ``--goal-reps`` gives the
   cells of 50 participants (where the goals are read) more MRTs than the others.
   Goals at 50 participants: median relative error <= 10% for generic_reward and tailored_reward,
   <= 20% for habituation_increment and habituation_decay; coverage of every identified parameter
   in 90-98%; a 100 x 50 fit under 10 s on one core.
2. **Held-out worlds** (values chosen once, below, never used to tune anything): one stochastic
   uniform and one stochastic Beta world, 50 participants x 50 days, the same table, reported apart.
3. **Misfit checks** (``checks.posterior_predictive`` / ``verdict``): the false-alarm rate (share
   of in-family logs called ``misfit``; goal <= 10%) over the fits of parts 1 and 2, and the
   detection rate on two out-of-family generators at 50 x 50 (``--goal-reps`` logs each), each
   fitted with the in-family (stochastic-uniform) model: (a) ``weekly`` - the stochastic-uniform world with +25 steps on
   every logged step count on days with ``day % 7`` in (5, 6); (b) ``heterogeneous_gains`` - the
   stochastic-uniform world where each participant's generic and correctly tailored gains are
   multiplied by independent ``exp(N(0, 0.3^2))`` factors (simulated by a loop over the days with
   ``environment.dynamics``). For each: which check flagged, and each check's rejection share.

Results are written to ``--out`` after each phase (partial results carry ``"complete": false``).
Timings are wall-clock on whatever else the machine runs; the JSON records the load average.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"  # before numpy is imported, here and in every worker

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import resource  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
import tracemalloc  # noqa: E402
from multiprocessing import Pool  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from bots_engine.calibration.checks import FAMILIES, posterior_predictive, verdict  # noqa: E402
from bots_engine.calibration.data import panel_from_rows  # noqa: E402
from bots_engine.calibration.fit import context_noise, fit_log  # noqa: E402
from bots_engine.calibration.model import PARAMETERS  # noqa: E402
from bots_engine.calibration.synthetic import simulate_mrt  # noqa: E402
from bots_engine.config import NUM_ACTIONS, DynamicsConfig, StudyConfig  # noqa: E402
from bots_engine.environment import dynamics as dyn  # noqa: E402
from bots_engine.sweeps.scenarios import load_scenario  # noqa: E402

DAYS = 50
SIZES = (10, 20, 50, 100)
MAIN_SCENARIOS = ("default", "fast-habituation", "stochastic-uniform", "stochastic-beta")
EXTRA_SCENARIOS = ("high-disengagement",)
GOAL_SIZE = 50
REL_ERROR_GOALS = {"generic_reward": 0.10, "tailored_reward": 0.10, "habituation_increment": 0.20,
                   "habituation_decay": 0.20}
COVERAGE_GOAL = (0.90, 0.98)
FALSE_ALARM_GOAL = 0.10
ONE_CORE_GOAL_S = 10.0
WEEKEND_BUMP = 25.0
GAIN_SPREAD = 0.3
SET_IDENTIFIED = ("disengagement_decay", "disengagement_increment", "disengagement_threshold")
CONTEXT_NOISE_LEVELS = (0.3, 0.6, 1.5)
PERFECT_INFERENCE = 0.1  # a context noise up to this is inferred perfectly (environment.dynamics)

# held-out worlds: fixed once, before any result was seen; never used to tune the fit
HELD_OUT: dict[str, dict] = {
    "heldout-uniform": dict(variant="stochastic", stochastic_kind="uniform", stochastic_width=0.15, step_noise_sd=8.0,
                            habituation_decay=0.2, habituation_increment=0.08, generic_reward=70.0,
                            tailored_reward=150.0, wrong_tailored_reward=20.0, baseline_steps=(5.0, 10.0),
                            disengagement_decay=0.15, disengagement_increment=0.3, disengagement_threshold=0.85),
    "heldout-beta": dict(variant="stochastic", stochastic_kind="beta", stochastic_concentration=60.0,
                         step_noise_sd=6.0, habituation_decay=0.3, habituation_increment=0.12, generic_reward=40.0,
                         tailored_reward=120.0, wrong_tailored_reward=10.0, baseline_steps=(20.0, 5.0),
                         disengagement_decay=0.05, disengagement_increment=0.25, disengagement_threshold=0.8),
}


def world(name: str) -> DynamicsConfig:
    if name in HELD_OUT:
        return DynamicsConfig.model_validate({**StudyConfig().dynamics.model_dump(), **HELD_OUT[name]})
    return load_scenario(name).apply(StudyConfig()).dynamics


# ----------------------------------------------------------------------------- generators
def weekly_log(dynamics: DynamicsConfig, n: int, days: int, seed: int):
    """The in-family MRT with +25 steps on every logged step count of days 5 and 6 of each week."""
    panel = simulate_mrt(dynamics, n, days, seed).panel
    weekend = np.isin(np.arange(panel.days) % 7, (5, 6))[None, :] & panel.observed
    reward = np.where(weekend, panel.reward + WEEKEND_BUMP, panel.reward)
    return dataclasses.replace(panel, reward=reward, source={**panel.source, "generator": "weekly"})


def heterogeneous_log(dynamics: DynamicsConfig, n: int, days: int, seed: int):
    """An MRT in ``dynamics`` where participant i's generic and tailored gains are scaled by exp(N(0, 0.3^2)) each."""
    rng = np.random.default_rng(seed)
    p = dynamics
    g_gain = p.generic_reward * np.exp(GAIN_SPREAD * rng.standard_normal(n))
    t_gain = p.tailored_reward * np.exp(GAIN_SPREAD * rng.standard_normal(n))
    w_gain = np.full(n, p.wrong_tailored_reward)
    mu = np.asarray(p.baseline_steps, dtype=float)
    h = np.full(n, dyn.INITIAL_HABITUATION)
    d = np.full(n, dyn.INITIAL_DISENGAGEMENT)
    c = np.zeros(n, dtype=np.int64)
    active = np.ones(n, dtype=bool)
    stochastic = p.variant == "stochastic"
    rows = {k: [] for k in ("participant", "day", "C", "action", "probability", "reward", "disengaged")}
    ids = np.arange(n)
    for day in range(days):
        if not active.any():
            break
        a = rng.integers(0, NUM_ACTIONS, size=n)
        message = a != 0
        correct = dyn.is_correct(a, c)
        h_new = dyn.next_habituation(h, message, p)
        d_new = dyn.next_disengagement(d, message, correct, p)
        if stochastic:
            h_new = dyn.perturb_unit(h_new, p, rng)
            d_new = dyn.perturb_unit(d_new, p, rng)
        gain = np.select([a == 1, correct & (a >= 2), a >= 2], [g_gain, t_gain, w_gain], 0.0)
        s = mu[c] + dyn.message_value(h_new, gain)
        if stochastic and p.step_noise_sd > 0:
            s = dyn.gamma_around(s, p.step_noise_sd, rng)
        left = active & (d_new >= p.disengagement_threshold)
        for key, v in (("participant", ids), ("day", np.full(n, day)), ("C", c), ("action", a),
                       ("probability", np.full(n, 1.0 / NUM_ACTIONS)), ("reward", np.where(left, 0.0, s)),
                       ("disengaged", left)):
            rows[key].append(v[active])
        h = np.where(active, h_new, h)
        d = np.where(active, d_new, d)
        active = active & ~left
        c = np.where(active, (rng.random(n) < 0.5).astype(np.int64), c)
    col = {k: np.concatenate(v) for k, v in rows.items()}
    return panel_from_rows(col["participant"], col["day"], col["C"], col["action"], col["reward"],
                           col["disengaged"].astype(bool), col["probability"], days,
                           {"simulated": True, "generator": "heterogeneous_gains", "seed": int(seed)})


# ----------------------------------------------------------------------------- one task (a worker)
def run_task(task: dict) -> dict:
    """Simulate one log, fit it, check it; ``task``: phase, cell, world, generator, n, seed, trace, ppc."""
    out = {k: task[k] for k in ("phase", "cell", "world", "generator", "n", "seed", "trace")}
    try:
        dynamics = world(task["world"])
        t0 = time.perf_counter()
        if task["generator"] == "in_family":
            panel = simulate_mrt(dynamics, task["n"], DAYS, task["seed"]).panel
        elif task["generator"] == "weekly":
            panel = weekly_log(dynamics, task["n"], DAYS, task["seed"])
        else:
            panel = heterogeneous_log(dynamics, task["n"], DAYS, task["seed"])
        out["simulate_s"] = time.perf_counter() - t0
        out["participants_left"] = int((panel.left >= 0).sum())
        out["observed_days"] = int(panel.observed.sum())
        if task["trace"]:
            tracemalloc.start()
        t0, c0 = time.perf_counter(), time.process_time()
        fit = fit_log(panel, dynamics, seed=task["seed"])
        out["fit_s"] = time.perf_counter() - t0
        out["fit_cpu_s"] = time.process_time() - c0
        if task["trace"]:
            out["peak_traced_mb"] = tracemalloc.get_traced_memory()[1] / 2**20
            tracemalloc.stop()
        out["estimates"] = {n: [e.estimate, e.lo95, e.hi95, bool(e.identified), bool(e.fixed)]
                            for n, e in fit.estimates.items()}
        if task["ppc"]:
            t0 = time.perf_counter()
            checks = posterior_predictive(fit)
            out["ppc_s"] = time.perf_counter() - t0
            out["verdict"] = verdict(checks)
            out["checks"] = {n: [float(c.p_value), bool(c.flag)] for n, c in checks.items()}
    except Exception as exc:  # a failed fit is a result too
        if tracemalloc.is_tracing():
            tracemalloc.stop()
        out["error"] = f"{type(exc).__name__}: {exc}"
        out["traceback"] = traceback.format_exc(limit=4)
    out["worker_maxrss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


# ----------------------------------------------------------------------------- summaries
def _se(p: float, n: int) -> float | None:
    return math.sqrt(p * (1 - p) / n) if n else None


def _r(x, k: int = 4):
    return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else round(float(x), k)


def parameter_table(results: list[dict], dynamics: DynamicsConfig) -> dict:
    ok = [r for r in results if "estimates" in r]
    table = {}
    for p in PARAMETERS:
        true = p.value(dynamics)
        rows = [r["estimates"][p.name] for r in ok if p.name in r["estimates"]]
        fixed = [x for x in rows if x[4]]
        free = [x for x in rows if not x[4]]
        entry: dict = {"true": true, "fits": len(rows)}
        if fixed and not free:
            entry["note"] = "fixed by the fit in every log (not estimated)"
            entry["fixed_share"] = 1.0
            table[p.name] = entry
            continue
        est = np.array([x[0] for x in free])
        lo = np.array([x[1] for x in free])
        hi = np.array([x[2] for x in free])
        ident = np.array([x[3] for x in free])
        err = est - true
        entry["fixed_share"] = _r(len(fixed) / len(rows)) if rows else None
        entry["bias"] = _r(float(err.mean()), 6)
        entry["bias_mc_se"] = _r(float(err.std(ddof=1) / math.sqrt(err.size)) if err.size > 1 else None, 6)
        entry["median_abs_error"] = _r(float(np.median(np.abs(err))), 6)
        if true != 0:
            entry["median_abs_rel_error"] = _r(float(np.median(np.abs(err) / abs(true))))
        else:
            entry["median_abs_rel_error"] = None
            entry["note"] = "true value is 0: read median_abs_error"
        entry["identified_share"] = _r(float(ident.mean()))
        covered = (lo <= true) & (true <= hi)
        tol = 1e-6 * max(1.0, abs(true))
        covered_tol = (lo - tol <= true) & (true <= hi + tol)
        n_id = int(ident.sum())
        cov = float(covered[ident].mean()) if n_id else None
        cov_tol = float(covered_tol[ident].mean()) if n_id else None
        entry["coverage_identified"] = _r(cov)
        entry["coverage_identified_mc_se"] = _r(_se(cov, n_id)) if n_id else None
        entry["coverage_identified_tol1e-6"] = _r(cov_tol)
        entry["n_identified"] = n_id
        entry["coverage_all"] = _r(float(covered.mean())) if covered.size else None
        entry["median_interval_width"] = _r(float(np.median(hi - lo)), 6) if hi.size else None
        entry["inverted_intervals"] = int((hi < lo).sum())  # hi95 < lo95: an engine bug, counted
        entry["estimate_outside_interval"] = int(((est < lo) | (est > hi)).sum())
        # an exact fit: intervals of the optimiser's round-off (the fit's least half-width is 1e-6 (1 + |estimate|))
        entry["degenerate"] = bool(hi.size and np.median(hi - lo) <= 1e-5 * (1.0 + abs(true)))
        table[p.name] = entry
    return table


def check_table(results: list[dict]) -> dict:
    ok = [r for r in results if "verdict" in r]
    n = len(ok)
    if not n:
        return {"logs": 0}
    rate = sum(r["verdict"] == "misfit" for r in ok) / n
    per = {}
    for name in FAMILIES:
        flags = [r["checks"][name][1] for r in ok]
        pv = [r["checks"][name][0] for r in ok]
        f = sum(flags) / n
        per[name] = {"flag_share": _r(f), "flag_share_mc_se": _r(_se(f, n)), "median_p": _r(statistics.median(pv)),
                     "share_p_below_0.05": _r(sum(x < 0.05 for x in pv) / n)}
    only = {}
    for r in ok:
        names = [k for k, v in r["checks"].items() if v[1]]
        key = "+".join(names) if names else "(none)"
        only[key] = only.get(key, 0) + 1
    return {"logs": n, "misfit_rate": _r(rate), "misfit_rate_mc_se": _r(_se(rate, n)), "by_check": per,
            "flag_patterns": dict(sorted(only.items(), key=lambda kv: -kv[1]))}


def cell_summary(results: list[dict], dynamics: DynamicsConfig) -> dict:
    ok = [r for r in results if "estimates" in r]
    plain = [r["fit_s"] for r in ok if not r["trace"]]
    cpu = [r["fit_cpu_s"] for r in ok if not r["trace"] and "fit_cpu_s" in r]
    traced = [r["peak_traced_mb"] for r in ok if r.get("peak_traced_mb") is not None]
    out = {"logs": len(results), "fits_ok": len(ok), "errors": [r["error"] for r in results if "error" in r][:5],
           "n_errors": sum("error" in r for r in results),
           "median_fit_s": _r(statistics.median(plain), 3) if plain else None,
           "p90_fit_s": _r(float(np.quantile(plain, 0.9)), 3) if plain else None,
           "median_fit_cpu_s": _r(statistics.median(cpu), 3) if cpu else None,
           "median_ppc_s": _r(statistics.median([r["ppc_s"] for r in ok if "ppc_s" in r]), 3)
           if any("ppc_s" in r for r in ok) else None,
           "peak_traced_mb_per_fit": _r(max(traced), 1) if traced else None,
           "traced_fits": len(traced),
           "worker_peak_rss_mb": _r(max(r["worker_maxrss_mb"] for r in results), 1) if results else None,
           "median_participants_left": statistics.median([r["participants_left"] for r in ok]) if ok else None,
           "median_observed_days": statistics.median([r["observed_days"] for r in ok]) if ok else None,
           "parameters": parameter_table(results, dynamics)}
    if any("verdict" in r for r in results):
        out["checks"] = check_table(results)
    return out


def goals(report: dict) -> list[dict]:
    out = []
    for phase in ("recovery", "held_out"):
        for scen, by_size in report.get(phase, {}).items():
            cell = by_size.get(str(GOAL_SIZE))
            if not cell:
                continue
            params = cell["parameters"]
            for name, limit in REL_ERROR_GOALS.items():
                v = params[name].get("median_abs_rel_error")
                out.append({"goal": f"median |rel. error| of {name} <= {limit:.0%}", "phase": phase, "world": scen,
                            "size": GOAL_SIZE, "value": v, "met": v is not None and v <= limit})
            exact_world = world(scen).variant == "deterministic"
            for name, e in params.items():
                perfect_context = name == "context_noise" and e["true"] <= PERFECT_INFERENCE
                if e.get("n_identified") and ((exact_world and name in SET_IDENTIFIED) or perfect_context):
                    # a deterministic world's leaving days are explained by a set of values, and perfect inference
                    # of the context by any noise up to 0.1: the set's bounds are certain, so the goal is that the
                    # set holds the truth in every fit
                    c = e["coverage_identified_tol1e-6"]
                    out.append({"goal": f"the identified set of {name} holds the truth in every fit", "phase": phase,
                                "world": scen, "size": GOAL_SIZE, "value": c, "n_identified": e["n_identified"],
                                "met": c == 1.0})
                    continue
                if e.get("n_identified"):
                    # covered within 1e-6 max(1, |true|): an exact fit's zero-width interval counts as covering
                    c, se = e["coverage_identified_tol1e-6"], e["coverage_identified_mc_se"]
                    se = _se(c, e["n_identified"])
                    met = COVERAGE_GOAL[0] <= c <= COVERAGE_GOAL[1] or (e["degenerate"] and c == 1.0)
                    out.append({"goal": f"coverage of {name} (identified fits) in 90-98%", "phase": phase,
                                "world": scen, "size": GOAL_SIZE, "value": c, "mc_se": se,
                                "strict_value": e["coverage_identified"], "degenerate_exact_fit": e["degenerate"],
                                "n_identified": e["n_identified"], "met": met,
                                "consistent_within_2se": (c + 2 * se >= COVERAGE_GOAL[0]
                                                          and c - 2 * se <= COVERAGE_GOAL[1])})
            chk = cell.get("checks")
            if chk and chk.get("logs"):
                out.append({"goal": f"false-alarm rate <= {FALSE_ALARM_GOAL:.0%}", "phase": phase, "world": scen,
                            "size": GOAL_SIZE, "value": chk["misfit_rate"], "mc_se": chk["misfit_rate_mc_se"],
                            "met": chk["misfit_rate"] <= FALSE_ALARM_GOAL})
    for sigma, level in report.get("context_noise", {}).get("levels", {}).items():
        c = level["P"]["coverage"]
        out.append({"goal": f"coverage of context_noise from P in 90-98% [sigma {sigma}]", "value": c,
                    "mc_se": level["P"]["mc_se"], "met": COVERAGE_GOAL[0] <= c <= COVERAGE_GOAL[1]})
    one = report.get("one_core_100x50_recheck") or report.get("one_core_100x50")
    if one:
        # CPU seconds of the fitting process where measured (what one core spends, whatever else the machine runs)
        v = one.get("cpu_median_s", one["median_s"])
        out.append({"goal": f"a 100x50 fit under {ONE_CORE_GOAL_S:g} s on one core", "value": v,
                    "measure": "process CPU s" if "cpu_median_s" in one else "wall s", "wall_median_s": one["median_s"],
                    "world": one.get("slowest_world", ""), "met": v < ONE_CORE_GOAL_S})
    return out


def context_noise_coverage(reps: int) -> dict:
    """Coverage of the context-noise interval from ``P`` and from ``L`` alone, ``reps`` 50 x 50 MRTs per level."""
    out: dict = {"reps": reps, "participants": GOAL_SIZE, "days": DAYS, "levels": {}}
    base = world("stochastic-uniform")
    for k, sigma in enumerate(CONTEXT_NOISE_LEVELS):
        dynamics = DynamicsConfig.model_validate({**base.model_dump(), "context_noise": sigma})
        rows: dict[str, list] = {"P": [], "L": []}
        for r in range(reps):
            panel = simulate_mrt(dynamics, GOAL_SIZE, DAYS, 5_000_000 + 1000 * k + r).panel
            for source, p in (("P", panel), ("L", dataclasses.replace(panel, sensed=None))):
                e = context_noise(p)
                rows[source].append((e.estimate, e.lo95, e.hi95, e.identified))
        level = {}
        for source, v in rows.items():
            a = np.array(v, dtype=float)
            cov = float(np.mean((a[:, 1] <= sigma) & (sigma <= a[:, 2])))
            level[source] = {"coverage": _r(cov), "mc_se": _r(_se(cov, reps)),
                             "median_abs_rel_error": _r(float(np.median(np.abs(a[:, 0] - sigma)) / sigma)),
                             "median_width": _r(float(np.median(a[:, 2] - a[:, 1]))),
                             "identified_share": _r(float(np.mean(a[:, 3])))}
        out["levels"][str(sigma)] = level
    return out


# ----------------------------------------------------------------------------- driver
def one_core_timing(repeats: int = 3) -> dict:
    """One 100 x 50 fit in this process (BLAS threads 1), median of ``repeats``, per world; the traced peak of one."""
    out: dict = {"participants": 100, "days": DAYS, "repeats": repeats, "load_average_before": list(os.getloadavg()),
                 "threads": {v: os.environ.get(v) for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                                                            "MKL_NUM_THREADS")}, "worlds": {}}
    for k, name in enumerate(("stochastic-uniform", "stochastic-beta", "default")):
        dynamics = world(name)
        panel = simulate_mrt(dynamics, 100, DAYS, 987_654 + k).panel
        times, cpu = [], []
        for _ in range(repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            fit_log(panel, dynamics, seed=1)
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        tracemalloc.start()
        fit_log(panel, dynamics, seed=1)
        peak = tracemalloc.get_traced_memory()[1] / 2**20
        tracemalloc.stop()
        out["worlds"][name] = {"times_s": [round(t, 3) for t in times], "median_s": round(statistics.median(times), 3),
                               "cpu_s": [round(t, 3) for t in cpu], "cpu_median_s": round(statistics.median(cpu), 3),
                               "peak_traced_mb": round(peak, 1)}
    out["median_s"] = max(w["median_s"] for w in out["worlds"].values())  # the slowest world's median (wall)
    out["cpu_median_s"] = max(w["cpu_median_s"] for w in out["worlds"].values())  # and its CPU seconds
    out["slowest_world"] = max(out["worlds"], key=lambda w: out["worlds"][w]["cpu_median_s"])
    out["load_average_after"] = list(os.getloadavg())
    return out


def engine_files() -> dict:
    """SHA-256 and modification time of the calibration package's files (the engine is edited concurrently)."""
    import hashlib

    root = Path(__file__).resolve().parents[1] / "bots_engine" / "calibration"
    return {f.name: {"sha256": hashlib.sha256(f.read_bytes()).hexdigest()[:16],
                     "mtime": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(f.stat().st_mtime))}
            for f in sorted(root.glob("*.py"))}


def make_tasks(phase: str, cells: list[tuple[str, str, str, int]], reps: int, ppc_sizes,
               goal_reps: int | None = None) -> list[dict]:
    """``cells``: (cell name, world, generator, n); the first rep of each cell is the traced one; cells of
    ``GOAL_SIZE`` participants get ``goal_reps`` MRTs (when given) instead of ``reps``."""
    tasks = []
    for ci, (cell, w, gen, n) in enumerate(cells):
        base = {"recovery": 1, "held_out": 2, "out_of_family": 3, "extra": 4}[phase] * 10_000_000 + ci * 10_000
        for rep in range(goal_reps if goal_reps and n == GOAL_SIZE else reps):
            tasks.append({"phase": phase, "cell": cell, "world": w, "generator": gen, "n": n, "seed": base + rep,
                          "trace": rep == 0, "ppc": n in ppc_sizes})
    tasks.sort(key=lambda t: (-t["n"], not t["trace"]))  # big fits first, for the pool's balance
    return tasks


def phase_cells(sizes, extra: bool) -> list[tuple[str, list[tuple[str, str, str, int]]]]:
    """The phases and their cells ``(cell name, world, generator, participants)``."""
    phases = [
        ("recovery", [(f"{s}|{n}", s, "in_family", n) for s in MAIN_SCENARIOS for n in sizes]),
        ("held_out", [(f"{w}|{GOAL_SIZE}", w, "in_family", GOAL_SIZE) for w in HELD_OUT]),
        ("out_of_family", [(f"{g}|{GOAL_SIZE}", "stochastic-uniform", g, GOAL_SIZE)
                           for g in ("weekly", "heterogeneous_gains")]),
    ]
    if extra:
        phases.append(("extra", [(f"{s}|{n}", s, "in_family", n) for s in EXTRA_SCENARIOS for n in sizes]))
    return phases


def summarise_phase(report: dict, phase: str, cells, results: dict[str, list], reps: int,
                    goal_reps: int | None = None) -> None:
    key = "recovery" if phase == "extra" else phase
    section = report.setdefault(key, {})
    for cell, w, gen, n in cells:
        dyn_w = world(w)
        res = sorted(results.get(cell, []), key=lambda r: r["seed"])
        if not res:
            continue
        want = goal_reps if goal_reps and n == GOAL_SIZE else reps
        if phase == "out_of_family":
            ok = [r for r in res if "estimates" in r]
            plain = [r["fit_s"] for r in ok if not r["trace"]]
            section[gen] = {"logs": len(res), "fitted_with": "stochastic-uniform", "participants": n, "days": DAYS,
                            "n_errors": sum("error" in r for r in res), "checks": check_table(res),
                            "median_fit_s": _r(statistics.median(plain), 3) if plain else None,
                            "parameters": parameter_table(res, dyn_w)}
            if len(res) < want:
                section[gen]["short_of_reps"] = f"{len(res)} of {want} logs"
        else:
            section.setdefault(w, {})[str(n)] = cell_summary(res, dyn_w)
            if len(res) < want:
                section[w][str(n)]["short_of_reps"] = f"{len(res)} of {want} logs"


def finish(report: dict) -> None:
    in_family = []
    for key in ("recovery", "held_out"):
        for w, by_size in report.get(key, {}).items():
            for n, cell in by_size.items():
                c = cell.get("checks")
                if c and c.get("logs"):
                    in_family.append({"world": w, "size": int(n), "logs": c["logs"],
                                      "false_alarm_rate": c["misfit_rate"], "mc_se": c["misfit_rate_mc_se"]})
    at50 = [x for x in in_family if x["size"] == GOAL_SIZE]
    tot = sum(x["logs"] for x in at50)
    pooled = sum(x["false_alarm_rate"] * x["logs"] for x in at50) / tot if tot else None
    report["false_alarms"] = {"per_world": in_family, f"pooled_at_{GOAL_SIZE}": _r(pooled),
                              f"pooled_at_{GOAL_SIZE}_mc_se": _r(_se(pooled, tot)) if tot else None,
                              f"logs_at_{GOAL_SIZE}": tot}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=50, help="simulated MRTs per cell (distinct seeds)")
    ap.add_argument("--goal-reps", type=int, default=None,
                    help=f"MRTs per cell of {GOAL_SIZE} participants (the goals' size), if more than --reps")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="benchmarks/results/fit_recovery.json")
    ap.add_argument("--sizes", default=",".join(map(str, SIZES)))
    ap.add_argument("--no-extra", action="store_true", help="skip the high-disengagement scenario")
    ap.add_argument("--raw", default=None, help="also write every fit's record here (JSON lines)")
    ap.add_argument("--from-raw", default=None,
                    help="rebuild --out from a --raw file of an earlier run (its settings must be given again)")
    ap.add_argument("--recheck-one-core", action="store_true",
                    help="only time the one-core 100x50 fits again and add them to the existing --out")
    ap.add_argument("--context-reps", type=int, default=200, help="MRTs per level of the context-noise coverage")
    ap.add_argument("--ppc-all-sizes", action="store_true",
                    help="run the posterior predictive checks at every size (default: only at 50)")
    args = ap.parse_args()
    sizes = tuple(int(s) for s in args.sizes.split(","))
    ppc_sizes = set(sizes) if args.ppc_all_sizes else {GOAL_SIZE}
    out_path = Path(args.out)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    started = time.time()
    report: dict = {"complete": False, "command": " ".join([Path(sys.executable).name] + sys.argv),
                    "machine": {"platform": platform.platform(), "python": platform.python_version(),
                                "cpus": os.cpu_count(), "load_average_at_start": list(os.getloadavg())},
                    "engine_files_at_start": engine_files(),
                    "settings": {"reps": args.reps, "goal_reps": args.goal_reps, "workers": args.workers, "days": DAYS,
                                 "sizes": list(sizes),
                                 "ppc_sizes": sorted(ppc_sizes), "held_out_worlds": HELD_OUT,
                                 "weekend_bump": WEEKEND_BUMP, "gain_spread_sd_log": GAIN_SPREAD,
                                 "traced_fits_per_cell": 1},
                    "phase_wall_s": {}}

    def save() -> None:
        if not args.from_raw:
            report["wall_s"] = round(time.time() - started, 1)
        report["goals"] = goals(report)
        report["goals_met"] = sum(bool(g["met"]) for g in report["goals"])
        report["goals_not_met"] = [f"{g['goal']} [{g.get('world', '')}]: {g['value']}" for g in report["goals"]
                                   if not g["met"]]
        tmp = out_path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(report, indent=1))
        tmp.replace(out_path)

    phases = phase_cells(sizes, not args.no_extra)
    if args.recheck_one_core:
        report = json.loads(out_path.read_text())
        report["one_core_100x50_recheck"] = {**one_core_timing(), "at": time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                                                                      time.gmtime()),
                                             "engine_files": engine_files()}
        args.from_raw = "(kept)"  # keep wall_s
        save()
        print(json.dumps(report["one_core_100x50_recheck"], indent=1))
        return
    if args.from_raw:
        records = [json.loads(line) for line in open(args.from_raw) if line.strip()]
        metas = [r for r in records if r.get("phase") == "meta"]
        head = metas[-1] if metas else None
        if head:
            for k in ("command", "machine", "one_core_100x50", "context_noise", "phase_wall_s", "wall_s",
                      "engine_files_at_start"):
                if k in head:
                    report[k] = head[k]
        for phase, cells in phases:
            results: dict[str, list] = {}
            for r in records:
                if r.get("phase") == phase:
                    results.setdefault(r["cell"], []).append(r)
            summarise_phase(report, phase, cells, results, args.reps, args.goal_reps)
        finish(report)
        report["complete"] = head is not None and "wall_s" in head
        report["rebuilt_from_raw"] = args.from_raw
        save()
        print(f"rebuilt {out_path}; goals met {report['goals_met']}/{len(report['goals'])}", flush=True)
        return

    raw = open(args.raw, "w") if args.raw else None

    def meta() -> None:
        if raw is not None:
            raw.write(json.dumps({"phase": "meta", **{k: report.get(k) for k in (
                "command", "machine", "one_core_100x50", "context_noise", "phase_wall_s", "wall_s",
                "engine_files_at_start")
                if k in report}}) + "\n")
            raw.flush()

    t0 = time.time()
    report["context_noise"] = context_noise_coverage(args.context_reps)
    report["phase_wall_s"]["context_noise"] = round(time.time() - t0, 1)
    print(f"context noise: {json.dumps(report['context_noise']['levels'])}", flush=True)
    t0 = time.time()
    report["one_core_100x50"] = one_core_timing()
    report["phase_wall_s"]["one_core"] = round(time.time() - t0, 1)
    print(f"one-core 100x50 fit: {report['one_core_100x50']['median_s']} s", flush=True)
    save()
    meta()
    with Pool(args.workers) as pool:
        for phase, cells in phases:
            t0 = time.time()
            tasks = make_tasks(phase, cells, args.reps, ppc_sizes if phase != "out_of_family" else {GOAL_SIZE},
                               args.goal_reps)
            results: dict[str, list] = {c[0]: [] for c in cells}
            done = 0
            for r in pool.imap_unordered(run_task, tasks, chunksize=1):
                results[r["cell"]].append(r)
                if raw is not None:
                    raw.write(json.dumps(r) + "\n")
                    raw.flush()
                done += 1
                if done % 25 == 0 or done == len(tasks):
                    print(f"[{phase}] {done}/{len(tasks)} ({time.time() - t0:.0f} s)", flush=True)
            summarise_phase(report, phase, cells, results, args.reps, args.goal_reps)
            report["phase_wall_s"][phase] = round(time.time() - t0, 1)
            finish(report)
            save()
    report["complete"] = True
    save()
    meta()
    print(f"done in {report['wall_s']} s; goals met {report['goals_met']}/{len(report['goals'])}", flush=True)


if __name__ == "__main__":
    main()
