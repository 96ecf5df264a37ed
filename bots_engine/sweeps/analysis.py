"""A sweep's operating characteristics: the tables a protocol or a grant needs, from the stored task results.

* :func:`tasks_table` - one row per task of the grid: where it sits, its status and metrics;
* :func:`summary_table` - one row per design point × scenario × method × space: the study-average
  return (mean, SE, 95% interval over repetitions), the paired gain over the reference method
  (TS(Update) by default: mean, SE, 95% interval and the share of repetitions it wins), the
  scenario's ceiling and the share of it reached, the recommended parameters' return on fresh
  participants, the disengagement rate and the study's calendar duration;
* :func:`per_round_table` - the mean return of each round, averaged over repetitions.

Common random numbers: every task of repetition ``r`` has the sweep's seed and ``r``, so at the same
design point and scenario every BOTS and TS method meets the *same MRT cohort* (round 0: same
participants, same random messages), every BOTS method of the same space the *same Sobol round*
(round 1: same points, same participants), and every method the same fresh participants scoring
its recommendation; later rounds share the random streams but not the draws, because the methods
act differently. Paired differences (method minus reference at the same repetition) therefore
cancel the MRT's and the Sobol round's noise. The tables are built in the grid's order from the
stored numbers only, so they are identical whatever ran them.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pandas as pd

from ..config import DynamicsConfig
from ..environment.ceiling import Ceiling, ceiling
from ..export.units import has_real_unit, to_real
from ..export.verdict import Pick, Verdict, separated_best
from ..study.summary import MeanSE
from .spec import Sweep, Task
from .store import SweepResults, write_atomic
from .tasks import METRICS

RETURN_METRICS = ("study_average_return", "post_mrt_average_return", "late_average_return", "final_round_return",
                  "recommended_return")

SHARED_DRAWS = ("at a design point and scenario, repetition r of every BOTS and TS method runs the same MRT cohort; "
                "every BOTS method of the same space the same Sobol round; every method's recommendation is scored "
                "on the same fresh participants. Later rounds share random streams, not draws.")


@functools.lru_cache(maxsize=256)
def _ceiling(dynamics_json: str, episode_length: int) -> Ceiling:
    return ceiling(DynamicsConfig.model_validate_json(dynamics_json), episode_length)


def ceiling_of(config) -> Ceiling:
    """The scenario ceiling of a task's config (exact DP or a Monte Carlo lower bound; cached)."""
    return _ceiling(config.dynamics.model_dump_json(), config.schedule.episode_length)


def return_bound(config) -> float:
    """The largest return a participant can have under ``config``'s dynamics (a generous bound).

    A day's step count is the baseline of its context plus at most the largest message gain; the
    stochastic variant draws it from a Gamma around that mean, bounded here at 50 standard
    deviations above it (never reached in practice).
    """
    d = config.dynamics
    per_day = max(d.baseline_steps) + max(d.generic_reward, d.tailored_reward, d.wrong_tailored_reward)
    if d.variant == "stochastic":
        per_day += 50.0 * d.step_noise_sd
    return config.schedule.episode_length * per_day * (1 + 1e-9) + 1e-6


def check_outcome(task: Task, row: dict) -> str | None:
    """What is impossible about a stored row for its task (a forged or misplaced result), or None.

    Returns are at least 0 and at most :func:`return_bound` of the task's config, the disengagement
    rate a share, the participants, rounds and calendar days those of its schedule; the post-MRT
    mean may be missing (NaN) only in a one-round study. The store has already checked types and
    finiteness (:func:`.store.parse_row`).
    """
    if row.get("status") != "done":
        return None
    cfg, m, per_round = task.config, row["metrics"], row["per_round"]
    where = f"task {task.key[:12]} ({task.design}, {task.scenario}, {task.method}, rep {task.repetition})"
    bound = return_bound(cfg)
    schedule = cfg.schedule
    if m["participants"] != schedule.total_participants or len(per_round) != schedule.num_rounds:
        return f"{where}: it holds {m['participants']} participant(s) in {len(per_round)} round(s); its schedule has " \
               f"{schedule.total_participants} in {schedule.num_rounds}"
    if m["duration_days"] != schedule.duration_days:
        return f"{where}: duration {m['duration_days']} days; its schedule takes {schedule.duration_days}"
    values = [(name, m[name]) for name in RETURN_METRICS] + [(f"round {r} mean return", v) for r, v in
                                                             enumerate(per_round)]
    for name, v in values:
        if v != v:
            if name == "post_mrt_average_return" and schedule.num_rounds == 1:
                continue
            return f"{where}: {name} is NaN"
        if not -1e-6 <= v <= bound:
            return f"{where}: {name} = {v:.6g} is impossible under its dynamics (0..{bound:,.1f})"
    rate = m["disengagement_rate"]
    if rate != rate or not 0.0 <= rate <= 1.0:
        return f"{where}: disengagement_rate = {rate!r} is not a share"
    return None


def row_checker(sweep: Sweep):
    """``check(key, row)`` for the store: :func:`check_outcome` of the task with that key (other keys pass)."""
    by_key = {t.key: t for t in sweep.tasks}

    def check(key: str, row: dict) -> str | None:
        task = by_key.get(key)
        return None if task is None else check_outcome(task, row)

    return check


def tasks_table(sweep: Sweep, rows: dict[str, dict]) -> pd.DataFrame:
    """One row per task in grid order; metrics empty where the task has not finished (status ``pending``)."""
    records = []
    for task in sweep.tasks:
        row = rows.get(task.key)
        rec = task.row()
        rec["status"] = "pending" if row is None else row["status"]
        for m in (*METRICS, "participants", "duration_days"):
            rec[m] = row["metrics"].get(m) if row is not None and row["metrics"] else np.nan
        rec["error"] = row["error"] if row is not None and row["status"] == "failed" else ""
        records.append(rec)
    table = pd.DataFrame(records)
    table["axis_value"] = pd.Series([t.axis_value for t in sweep.tasks], dtype=object)  # 5 stays 5, not 5.0
    return table


GROUP = ["design", "entry", "axis_field", "axis_value", "scenario", "method", "space"]


def summary_table(sweep: Sweep, rows: dict[str, dict]) -> pd.DataFrame:
    """One row per design point × scenario × method × space (see the module docstring)."""
    tasks = tasks_table(sweep, rows)
    done = tasks[tasks["status"] == "done"]
    reference = sweep.spec.reference
    task_of: dict[tuple[str, str, str, str], Task] = {}
    for t in sweep.tasks:
        task_of.setdefault((t.design, t.scenario, t.method, t.space), t)
    out = []
    for (design, scenario, method, space), group in tasks.groupby(["design", "scenario", "method", "space"],
                                                                  sort=False):
        first = task_of[(design, scenario, method, space)]
        ok = done[(done["design"] == design) & (done["scenario"] == scenario) & (done["method"] == method)
                  & (done["space"] == space)]
        cfg = first.config
        ceil = ceiling_of(cfg)
        rec = {"design": design, "entry": first.entry, "axis_field": first.axis_field,
               "axis_value": first.axis_value, "scenario": scenario, "method": method, "space": space,
               "reps_done": int(len(ok)), "reps_failed": int((group["status"] == "failed").sum()),
               "reps_planned": int(len(group))}
        study = MeanSE.of(ok["study_average_return"].tolist()) if len(ok) else None
        rec |= _mean_columns("study_average_return", study)
        rec["post_mrt_average_return"] = float(ok["post_mrt_average_return"].mean()) if len(ok) else np.nan
        rec |= _mean_columns("recommended_return", MeanSE.of(ok["recommended_return"].tolist()) if len(ok) else None)
        if has_real_unit(cfg.dynamics):  # the designer's real unit, beside the model's (the design's own scale)
            rec["real_unit"] = cfg.dynamics.real_unit
            rec["study_average_return_real"] = to_real(cfg.dynamics, rec["study_average_return"])
        rec["disengagement_rate"] = float(ok["disengagement_rate"].mean()) if len(ok) else np.nan
        rec["duration_days"] = int(cfg.schedule.duration_days)
        rec["ceiling"], rec["ceiling_se"], rec["ceiling_method"] = ceil.value, ceil.se, ceil.method
        rec["share_of_ceiling"] = rec["study_average_return"] / ceil.value if len(ok) else np.nan
        rec["gap_to_ceiling"] = ceil.value - rec["study_average_return"] if len(ok) else np.nan
        rec |= _paired(done, design, scenario, method, space, reference, sweep.spec.margin, sweep.spec.half_width)
        out.append(rec)
    return pd.DataFrame(out)


def _mean_columns(name: str, m: MeanSE | None) -> dict:
    if m is None:
        return {name: np.nan, f"{name}_se": np.nan, f"{name}_lo95": np.nan, f"{name}_hi95": np.nan}
    ci = m.ci95 or (np.nan, np.nan)
    return {name: m.mean, f"{name}_se": m.se, f"{name}_lo95": ci[0], f"{name}_hi95": ci[1]}


VERDICT_COLUMNS = ("gain_over_reference", "gain_se", "gain_lo95", "gain_hi95", "win_share", "paired_reps", "margin",
                   "p_gain_above_margin", "target_half_width", "reps_needed", "reps_to_separate", "verdict",
                   "mc_warning")


def paired_values(done: pd.DataFrame, design: str, scenario: str, method: str, space: str,
                  reference: str) -> tuple[pd.Series, pd.Series]:
    """The study-average returns of a row and of the reference at the same design point and scenario, on the
    repetitions both finished (indexed by repetition, in order)."""
    mine = done[(done["design"] == design) & (done["scenario"] == scenario) & (done["method"] == method)
                & (done["space"] == space)].set_index("rep")["study_average_return"]
    ref = done[(done["design"] == design) & (done["scenario"] == scenario) & (done["method"] == reference)]
    ref = ref.groupby("rep")["study_average_return"].first()
    common = mine.index.intersection(ref.index).sort_values()
    return mine.loc[common], ref.loc[common]


def verdict_of(done: pd.DataFrame, design: str, scenario: str, method: str, space: str, reference: str,
               margin: float = 0.0, half_width: float | None = None) -> Verdict | None:
    """The :class:`~bots_engine.export.verdict.Verdict` of a row against the reference (None: nothing paired)."""
    from ..methods import get_method

    mine, ref = paired_values(done, design, scenario, method, space, reference)
    if not len(mine):
        return None
    label = get_method(method).label + ("" if space == "-" else f", {space}")
    return Verdict(f"{design}: {label}", get_method(reference).label,
                   tuple(float(x) for x in (mine - ref).to_numpy(dtype=float)), float(ref.mean()), margin, half_width)


def _paired(done: pd.DataFrame, design: str, scenario: str, method: str, space: str, reference: str | None,
            margin: float = 0.0, half_width: float | None = None) -> dict:
    """Method minus reference, repetition by repetition, at the same design point and scenario (the verdict's columns)."""
    empty = dict.fromkeys(VERDICT_COLUMNS, np.nan) | {"paired_reps": 0, "margin": margin, "verdict": "", "mc_warning": ""}
    if reference is None or method == reference:
        return empty
    v = verdict_of(done, design, scenario, method, space, reference, margin, half_width)
    if v is None:
        return empty
    ci = v.interval or (np.nan, np.nan)
    return {"gain_over_reference": v.gain, "gain_se": v.se if v.n > 1 else 0.0, "gain_lo95": ci[0], "gain_hi95": ci[1],
            "win_share": v.win_share, "paired_reps": v.n, "margin": margin, "p_gain_above_margin": v.p_above_margin,
            "target_half_width": v.width, "reps_needed": np.nan if v.reps_needed is None else v.reps_needed,
            "reps_to_separate": np.nan if v.reps_to_separate is None else v.reps_to_separate, "verdict": v.status,
            "mc_warning": "; ".join(v.caveats())}


def per_round_table(sweep: Sweep, rows: dict[str, dict]) -> pd.DataFrame:
    """Mean return of each round, averaged over the finished repetitions, per design × scenario × method × space."""
    collected: dict[tuple, list[list[float]]] = {}
    for task in sweep.tasks:
        row = rows.get(task.key)
        if row is not None and row["status"] == "done":
            collected.setdefault((task.design, task.scenario, task.method, task.space), []).append(row["per_round"])
    out = []
    for (design, scenario, method, space), series in collected.items():
        arr = np.asarray(series, dtype=float)
        for r, value in enumerate(arr.mean(axis=0)):
            out.append({"design": design, "scenario": scenario, "method": method, "space": space, "round": r,
                        "mean_return": float(value), "reps": int(arr.shape[0])})
    return pd.DataFrame(out)


def write_tables(sweep: Sweep, results: SweepResults, folder: str | Path) -> list[Path]:
    """``tasks.csv``, ``summary.csv`` and ``per_round.csv`` in ``folder`` (each under a unique temporary name, then
    moved into place: two writers never share a temporary file, and a failed write leaves nothing behind)."""
    rows = results.rows()
    folder = Path(folder)
    paths = []
    for name, table in (("tasks", tasks_table(sweep, rows)), ("summary", summary_table(sweep, rows)),
                        ("per_round", per_round_table(sweep, rows))):
        paths.append(write_atomic(folder / f"{name}.csv", lambda f, t=table: t.to_csv(f, index=False)))
    return paths


# ----------------------------------------------------------------------------- picks that respect uncertainty
ROBUST_QUANTILE = 0.25  # the robust pick's lower quantile over repetitions and scenarios (the Oralytics criterion)
BOOTSTRAP_DRAWS = 1000


def _share_by_rep(done: pd.DataFrame, summary: pd.DataFrame, method: str, space: str) -> dict[str, dict[str, dict]]:
    """design -> scenario -> {repetition: share of the scenario's ceiling} for one method and space."""
    ceilings = dict(zip(summary["scenario"], summary["ceiling"]))
    sub = done[(done["method"] == method) & (done["space"] == space)]
    out: dict[str, dict[str, dict]] = {}
    for (design, scenario), g in sub.groupby(["design", "scenario"], sort=False):
        out.setdefault(design, {})[scenario] = dict(zip(g["rep"].astype(int), g["study_average_return"]
                                                        / float(ceilings[scenario])))
    return out


def _quantile_pick(values: dict[str, dict[str, dict]], scenarios: list[str], seed: int = 0) -> tuple[Pick | None, dict]:
    """The design with the largest 25th percentile of its shares over repetitions × scenarios, and whether a paired
    bootstrap over repetitions separates it from each rival (returns the pick and each design's quantile)."""
    complete = {d: v for d, v in values.items() if all(s in v for s in scenarios)}
    q = {d: float(np.quantile([x for s in scenarios for x in v[s].values()], ROBUST_QUANTILE)) for d, v in
         complete.items()}
    if not q:
        return None, q
    leader = max(q, key=lambda d: q[d])
    reps = sorted(set.intersection(*[set(v[s]) for v in complete.values() for s in scenarios]))
    tied = [leader]
    if len(q) == 1:
        return Pick(leader, leader, (leader,)), q
    if len(reps) < 2:
        return Pick(None, leader, tuple(q)), q
    idx = np.random.default_rng(seed).integers(0, len(reps), size=(BOOTSTRAP_DRAWS, len(reps)))

    def boot(design: str) -> np.ndarray:  # (draws,): the quantile of each resample of the repetitions
        table = np.array([[complete[design][s][r] for r in reps] for s in scenarios])  # (scenarios, reps)
        return np.quantile(table[:, idx].transpose(1, 0, 2).reshape(BOOTSTRAP_DRAWS, -1), ROBUST_QUANTILE, axis=1)

    lead = boot(leader)
    for rival in q:
        if rival != leader and np.quantile(lead - boot(rival), 0.025) <= 0:
            tied.append(rival)
    return Pick(leader if len(tied) == 1 else None, leader, tuple(tied)), q


def design_picks(sweep: Sweep, rows: dict[str, dict], summary: pd.DataFrame | None = None,
                 tasks: pd.DataFrame | None = None) -> list[dict]:
    """Per method and space with two designs or more (not the reference's where others ran): the best design in each
    scenario, the max-min robust design and the lower-quantile robust design - each starred only where paired 95%
    intervals separate it from every rival, else the designs it cannot be told from
    (:func:`~bots_engine.export.verdict.separated_best`). ``summary`` / ``tasks``: the tables, if already made.

    Each entry: ``method``, ``space``, ``scenarios``, ``designs``, ``best`` (scenario -> Pick), ``maxmin`` (Pick),
    ``worst`` (design -> its worst scenario's mean share), ``quantile`` (Pick or None), ``q25`` (design -> its
    25th percentile over repetitions × scenarios).
    """
    summary = summary_table(sweep, rows) if summary is None else summary
    tasks = tasks_table(sweep, rows) if tasks is None else tasks
    done = tasks[tasks["status"] == "done"]
    spec = sweep.spec
    out = []
    for method, space in dict.fromkeys(zip(summary["method"], summary["space"])):
        if method == spec.reference and len(spec.all_methods) > 1:
            continue
        values = _share_by_rep(done, summary, method, space)
        if len(values) < 2:  # a pick needs two designs or more to choose between
            continue
        scenarios = [s for s in dict.fromkeys(summary["scenario"]) if any(s in v for v in values.values())]
        designs = [d for d in dict.fromkeys(summary["design"]) if d in values]
        best = {s: separated_best({d: values[d][s] for d in designs if s in values[d]}) for s in scenarios}
        complete = [d for d in designs if all(s in values[d] for s in scenarios)]
        mean_of = {d: {s: float(np.mean(list(values[d][s].values()))) for s in scenarios} for d in complete}
        worst_of = {d: min(scenarios, key=mean_of[d].__getitem__) for d in complete}
        worst = {d: float(np.mean(list(values[d][worst_of[d]].values()))) for d in complete}
        maxmin = separated_best({d: values[d][worst_of[d]] for d in complete})
        quantile, q25 = _quantile_pick({d: values[d] for d in complete}, scenarios, seed=spec.seed)
        out.append({"method": method, "space": space, "scenarios": scenarios, "designs": designs, "best": best,
                    "maxmin": maxmin, "worst": worst, "quantile": quantile, "q25": q25})
    return out
