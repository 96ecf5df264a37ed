"""Compare: BOTS variants and every baseline across designs and schedules, cached on disk; the toy MDPs.

Both tabs run as background jobs on the server (:mod:`app.runs`): the page shows their progress,
they go on while the user looks elsewhere, and a reload finds them again (``?compare=`` and
``?toy=`` in the URL).
"""

from __future__ import annotations

import warnings

import pandas as pd
import streamlit as st

from app import jobs, panels, runs, state
from bots_engine.baselines.q_learning import QLearningConfig
from bots_engine.config import ConfigError, effective_prior_mode
from bots_engine.export import charts
from bots_engine.export.report import Section, html_report
from bots_engine.export.units import has_real_unit, to_real
from bots_engine.methods import METHOD_NAMES, get_method
from bots_engine.simulation.cache import CacheEntryWarning, cache_path, default_cache_dir, load_cached_summary
from bots_engine.simulation.toy_mdp_demo import METHOD_NAMES as TOY_METHODS
from bots_engine.simulation.toy_mdp_demo import ToyDemoSettings
from bots_engine.study.summary import StudySummary, format_number, format_percent

CURRENT = "current design (Design & simulate page)"
REFERENCE = runs.REFERENCE  # every design is also run with TS(Update), the verdict's reference

st.title("Compare methods and schedules")
st.caption("Run several designs and methods under the same participants and rounds, with repeated simulated studies. "
           "Every result is stored on disk, so nothing is ever computed twice. Returns are a participant's total "
           "daily step count over the episode, in the model's units.")

state.init_defaults({"cmp.presets": [state.DEFAULT_PRESET], "cmp.methods": ["bots-budget", "turbo-qei", "ts-update"],
                     "cmp.reps": 3, "cmp.margin": 0.0,
                     "cmp.priors": ["fixed", "update"],
                     "toy.mdp": 2, "toy.episodes": 50, "toy.reps": 2, "toy.seed": 0,
                     "toy.q_decay": QLearningConfig().epsilon_decay_rate})
tab_cmp, tab_toy = st.tabs(["Methods & schedules", "Toy MDPs"])


# ----------------------------------------------------------------------------- combinations
def _combos() -> tuple[list[dict], list[str]]:
    """(source, method, config, reps) of every selected combination, and the problems met building them."""
    sources = list(st.session_state.get("cmp.presets", []))
    methods = list(st.session_state.get("cmp.methods", []))
    priors = list(st.session_state.get("cmp.priors", []))
    reps = st.session_state.get("cmp.reps")
    combos, problems = [], []
    if not priors:
        problems.append("Prior modes: choose fixed, update or both")
    if not sources:
        problems.append("Designs: choose at least one design (a preset or the current design)")
    if not methods:
        problems.append("Methods: choose at least one method")
    if not isinstance(reps, int) or not 1 <= reps <= 1000:
        problems.append(f"Repetitions: must be a whole number in 1..1000, got {reps!r}")
    if problems:
        return [], problems
    for src in sources:
        try:
            base = state.design_config() if src == CURRENT else state.preset_config(src)
        except ConfigError as exc:
            problems.append(f"{src}: " + "; ".join(exc.problems))
            continue
        for m in methods:
            modes: set[str] = set()  # TS(Fixed) / TS(Update) fix their own prior mode: they run once
            for prior in priors:
                try:
                    cfg = base.with_overrides(optimiser={"method": m}, policy={"prior_mode": prior}, repetitions=reps)
                except ConfigError as exc:
                    problems.append(f"{src} with {m}: " + "; ".join(exc.problems))
                    continue
                mode = effective_prior_mode(cfg)
                if mode in modes:
                    continue
                modes.add(mode)
                if mode != prior:  # the method's own mode, also in its config (the one the cache is keyed on)
                    cfg = cfg.with_overrides(policy={"prior_mode": mode})
                combos.append({"source": "current design" if src == CURRENT else src.removesuffix(".toml"),
                               "method": m, "config": cfg, "reps": reps})
        if REFERENCE not in methods and methods:  # the verdict's reference, run for every design (cheap)
            cfg = base.with_overrides(optimiser={"method": REFERENCE}, repetitions=reps)
            combos.append({"source": "current design" if src == CURRENT else src.removesuffix(".toml"),
                           "method": REFERENCE, "config": cfg.with_overrides(policy={"prior_mode": effective_prior_mode(
                               cfg)}), "reps": reps, "added": True})
    return combos, problems


def _start() -> None:
    combos, problems = _combos()
    if not problems:
        state.start_job(state.COMPARE_KEY, (runs.CompareJob(combos=combos,
                                                                      cache_dir=str(default_cache_dir()))))


def _stop() -> None:
    state.stop_job(state.COMPARE_KEY, "compare")


def _cached(config, reps: int) -> bool:
    """Whether the cache holds a valid entry (read and checked as the comparison will read it; a bad one is a miss)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CacheEntryWarning)  # the comparison itself says so when it recomputes
        return cache_path(config, reps).is_file() and load_cached_summary(config, reps) is not None


def _ceiling_columns(config, s: StudySummary) -> dict:
    """The class ceiling of a combination's config (from the cache only) and its all-participant bound."""
    from bots_engine.simulation.cache import cached_class_ceiling

    c = cached_class_ceiling(config, compute=False)
    if c is None:
        return {"class ceiling": None, "class bound": None, "share of bound": None}
    bound = c.study_bound(config.schedule)
    return {"class ceiling": c.value, "class bound": bound, "share of bound": s.study_average_return.mean / bound}


def verdicts(results: list[tuple[dict, StudySummary, bool]], margin: float = 0.0) -> list:
    """Per result, its paired verdict against TS(Update) on the same design - the same seeds, repetition by repetition
    (None for TS(Update) itself, or where the design has no TS(Update) result)."""
    from bots_engine.export.verdict import paired_verdict

    reference = {combo["source"]: s for combo, s, _ in results if combo["method"] == REFERENCE}
    out = []
    for combo, s, _ in results:
        ref = reference.get(combo["source"])
        k = 0 if ref is None else min(len(s.study_average_return.values), len(ref.study_average_return.values))
        out.append(None if combo["method"] == REFERENCE or k == 0 or ref is None else paired_verdict(
            s.label, s.study_average_return.values[:k], ref.label, ref.study_average_return.values[:k], margin))
    return out


def _verdict_columns(combo: dict, v) -> dict:
    """The table's verdict columns of one combination (``v``: its :func:`verdicts` entry)."""
    from bots_engine.export.verdict import STATUS_SHORT

    if v is None:
        return {"gain over TS(Update)": None, "gain 95% low": None, "gain 95% high": None, "wins": None,
                "P(gain > margin)": None, "verdict": "reference" if combo["method"] == REFERENCE else ""}
    ci = v.interval or (None, None)
    words = {k: w.replace("the reference", "TS(Update)") for k, w in STATUS_SHORT.items()}
    return {"gain over TS(Update)": v.gain, "gain 95% low": ci[0], "gain 95% high": ci[1], "wins": v.win_share,
            "P(gain > margin)": None if v.n < 2 else v.p_above_margin, "verdict": words[v.status]}


def results_table(results: list[tuple[dict, StudySummary, bool]], margin: float = 0.0) -> pd.DataFrame:
    """One row per combination, every figure a number (mean, SE, 95% interval over the repetitions), the design columns
    that tell designs apart (space, budget, schedule, episode, calendar) and the paired verdict against TS(Update)."""
    rows = []
    for (combo, s, cached), v in zip(results, verdicts(results, margin)):
        ci = s.study_average_return.ci95 or (float("nan"), float("nan"))
        cfg = combo["config"]
        rows.append({"design": combo["source"], "schedule": s.schedule, "rounds": cfg.schedule.num_rounds,
                     "space": cfg.policy.space if get_method(cfg.optimiser.method).family == "bots" else "-",
                     "participants": cfg.schedule.total_participants, "episode days": cfg.schedule.episode_length,
                     "study days": cfg.schedule.duration_days,
                     "method": s.label + (" (reference, added)" if combo.get("added") else ""),
                     "prior mode": s.prior_mode, "reps": s.reps,
                     "study-average return": s.study_average_return.mean, "SE": s.study_average_return.se,
                     "95% low": ci[0], "95% high": ci[1],
                     **({f"study-average return ({cfg.dynamics.real_unit})": to_real(cfg.dynamics,
                                                                                     s.study_average_return.mean)}
                        if has_real_unit(cfg.dynamics) else {}),
                     **_verdict_columns(combo, v),
                     "post-MRT average": s.post_mrt_average_return.mean,
                     "recommended-parameter return": s.recommended_return.mean,
                     "recommended SE": s.recommended_return.se, "disengagement": s.disengagement_rate.mean,
                     "optimal ceiling": s.optimal_return, **_ceiling_columns(combo["config"], s),
                     "s per study": s.seconds_per_study,
                     "source": "cached" if cached else "computed"})
    return pd.DataFrame(rows)


NUMBER = st.column_config.NumberColumn
TABLE_FORMAT = {c: NUMBER(format="%.1f") for c in ("study-average return", "SE", "95% low", "95% high",
                                                     "gain over TS(Update)", "gain 95% low", "gain 95% high",
                                                     "post-MRT average", "recommended-parameter return",
                                                     "recommended SE", "optimal ceiling", "class ceiling",
                                                     "class bound")}
PERCENT = ("disengagement", "share of bound", "wins", "P(gain > margin)")
TABLE_FORMAT |= {"s per study": NUMBER(format="%.2f")} | {c: NUMBER(format="percent") for c in PERCENT}


def _figure_points(table: pd.DataFrame) -> list[dict]:
    """Points of the schedule chart: a line joins the schedules of one method only across designs that share the
    budget and the episode length (the Figure-1 question); designs that differ in them are separate series."""
    by_prior = table.groupby("method")["prior mode"].nunique().gt(1).any()  # both prior modes: one line each
    by_design = (table.duplicated(["method", "prior mode", "schedule"]).any()  # one schedule from two designs
                 or table[["participants", "episode days"]].drop_duplicates().shape[0] > 1)
    return [{"method": r["method"] + (f", {r['prior mode']} prior" if by_prior else "")
             + (f" [{r['design']}]" if by_design else ""), "schedule": r["schedule"], "rounds": r["rounds"],
             "mean": r["study-average return"], "se": r["SE"]} for _, r in table.iterrows()]


def gain_series(results: list[tuple[dict, StudySummary, bool]]) -> dict:
    """label -> the paired gain over TS(Update) after each repetition (for the convergence chart)."""
    return {f"{combo['source']} | {s.label}, {s.prior_mode} prior": v.convergence()
            for (combo, s, _), v in zip(results, verdicts(results)) if v is not None and v.n > 1}


def report_html(table: pd.DataFrame, figure, combos: list[dict], gains: dict | None = None) -> str:
    shown = table.copy()
    for c in shown.columns:
        if c in PERCENT:  # shares as percentages, as the page shows them
            shown[c] = shown[c].map(format_percent)
        elif c in TABLE_FORMAT:
            digits = 2 if c == "s per study" else 1
            shown[c] = shown[c].map(lambda v, d=digits: format_number(v, d))
    configs = "\n\n".join(f"# {c['source']} with {c['method']} ({c['reps']} repetitions, seed {c['config'].seed})\n"
                          + c["config"].to_toml() for c in combos)
    return html_report("BOTS study designer: comparison", [
        Section("Results", "Study-average return over all participants of the study (MRT and Sobol included), mean "
                "over repetitions with its standard error and 95% interval (Student's t). Returns are a participant's "
                "total daily step count over the episode, in the model's units. Every repetition index gives every "
                "method the same seed, so the gain over TS(Update) is paired repetition by repetition: its 95% "
                "interval (Student's t), the share of repetitions won and P(gain > margin), the probability that the "
                "mean gain exceeds the margin under the flat-prior posterior of the mean. 'Beats' needs the whole "
                "interval above the margin; otherwise the design is 'not distinguishable' from TS(Update).",
                tables=[shown]),
        Section("By schedule", "Schedules ordered by their number of rounds; bars are ± 1 SE.", figures=[figure]),
        Section("Monte Carlo convergence", "The paired gain over TS(Update) after each repetition with its 95% "
                "interval: where a band has settled clear of 0, more repetitions would not change the verdict."
                if gains else "Fewer than two repetitions: no convergence to show.",
                figures=[charts.gain_convergence(gains)] if gains else []),
        Section("The exact configs", "Each combination as `bots run` takes it: `bots run FILE --reps N` reproduces "
                "its row.", code=configs),
    ], subtitle=f"{len(table)} combinations")


with tab_cmp:
    names = state.preset_names()
    c1, c2 = st.columns(2)  # the Methods box wide enough to show its chips
    with c1:
        st.multiselect("Designs", [CURRENT, *names], key="cmp.presets",
                       help="presets from presets/ (the figure1-* files are the paper's seven schedules) and the design "
                            "on the Design & simulate page")
        st.button("Select the seven Figure-1 schedules", key="btn.cmp_fig1",
                  on_click=lambda: st.session_state.update(
                      {"cmp.presets": [n for n in names if n.startswith("figure1-")]}))
    with c2:
        st.multiselect("Methods", list(METHOD_NAMES), key="cmp.methods", format_func=lambda m: get_method(m).display,
                       help="each design is run with each method, with its other settings unchanged")
        st.number_input("Repetitions", key="cmp.reps", step=1, min_value=1, max_value=1000,
                        help="independent simulated studies per design and method (the paper uses 10)")
        st.number_input("Margin that matters (return units)", key="cmp.margin", min_value=0.0, max_value=1e6,
                        step=10.0, help="the gain over TS(Update) worth having: the table gives P(gain > margin); 0 = "
                                        "any gain. TS(Update) runs with every design as the reference.")
        st.multiselect("Prior modes", ["fixed", "update"], key="cmp.priors",
                       help="fixed: every round starts from the MRT prior (the paper's Figure-1 presets); update: the "
                            "prior is refitted to all data before each round - worth 100-400 per participant in the "
                            "measurements. TS(Fixed) and TS(Update) keep their own.")
    combos, problems = _combos()
    job = state.job_of(state.COMPARE_KEY, "compare")
    running = job is not None and job.running
    b1, b2, b3 = st.columns([2, 1, 5])
    with b1:
        st.button("Run comparison", key="btn.cmp_run", type="primary", on_click=_start,
                  disabled=bool(problems) or running)
    with b2:
        st.button("Stop", key="btn.cmp_stop", on_click=_stop, disabled=not running or not state.may_stop(job),
                  help="stop after the repetition in progress; finished combinations stay in the cache")
    if problems:
        for p in problems:
            st.error(state.md(p))
    else:
        cached = [c for c in combos if _cached(c["config"], c["reps"])]
        todo = [c for c in combos if c not in cached]
        seconds = sum(runs.estimate_seconds(c["config"], c["reps"]) for c in todo)
        with b3:
            what = (f"all {len(cached)} already in the cache" if not todo else
                    f"{len(cached)} already in the cache, the rest ≈ {jobs.format_duration(seconds)} on this machine")
            added = sum(bool(c.get("added")) for c in combos)
            st.caption(f"{len(combos)} combination{'s' if len(combos) != 1 else ''} × {combos[0]['reps']} repetitions: "
                       f"{what}." + (f" ({added} of them TS(Update), added as the reference every design is compared "
                                     "with.)" if added else ""))
        st.caption(f"The cache ({default_cache_dir()}; set BOTS_CACHE_DIR for another folder) keeps every summary, keyed "
                   "on the settings that change a result and the engine's version: designs that differ only in their "
                   "name or calendar share results, and a changed engine never reuses old ones.")

    if running:
        panels.job_progress(state.COMPARE_KEY, "compare", lambda j: f"{j.done} of {j.total} repetitions - {j.detail}")
    elif job is not None:
        if job.status == "stopped":
            st.warning(f"Stopped after {len(job.results)} of {len(job.combos)} combinations; Run continues from the "
                       "cache.")
        elif job.status == "failed":
            st.error(f"The comparison failed: {state.md(job.message)}")
        for w in job.warnings[:10]:
            st.warning(state.md(w))
        if job.results:
            table = results_table(job.results, float(st.session_state.get("cmp.margin") or 0.0))
            n_cached = int((table["source"] == "cached").sum())
            st.success(f"{len(table)} result{'s' if len(table) != 1 else ''}: {n_cached} cached, "
                       f"{len(table) - n_cached} computed now.")
            for _, r in table[table["verdict"].isin(["beats TS(Update)", "worse than TS(Update)",
                                                     "not distinguishable"])].iterrows():
                st.markdown(state.md(f"{r['design']} with {r['method']} ({r['prior mode']} prior): {r['verdict']} - "
                                     "paired gain "
                                     f"{r['gain over TS(Update)']:+,.1f} (95% interval {r['gain 95% low']:+,.1f} to "
                                     f"{r['gain 95% high']:+,.1f}), wins {r['wins']:.0%} of {r['reps']} repetitions"))
            if int(table["reps"].min()) < 3:
                st.warning("Monte Carlo error: with fewer than 3 repetitions the intervals are missing or very wide "
                           "and the designs cannot be told apart; the Design & simulate page's verdict says how many "
                           "repetitions a decision needs.")
            st.dataframe(table.drop(columns=["rounds"]), hide_index=True, key="df.cmp.table", column_config=TABLE_FORMAT)
            optimal = next((v for v in table["optimal ceiling"] if v is not None and v == v), None)
            fig = charts.schedule_comparison(_figure_points(table), optimal)
            st.plotly_chart(fig, key="chart.cmp.schedules")
            st.caption("As in the paper's Figure 1: schedules ordered by their number of rounds; bands are ± 1 standard "
                       "error over repetitions; the dashed black line is the optimal ceiling of the dynamics.")
            from bots_engine.simulation.cache import cached_class_ceiling

            missing = [c["config"] for c in job.combos if get_method(c["config"].optimiser.method).family != "rl"
                       and cached_class_ceiling(c["config"], compute=False) is None]
            ceilings = state.job_of(state.CEILINGS_KEY, "ceiling")
            if ceilings is not None and ceilings.running:
                c1, c2 = st.columns([6, 1])
                with c1:
                    panels.job_progress(state.CEILINGS_KEY, "ceiling", lambda j: f"Class ceilings: {j.detail}")
                c2.button("Stop", key="btn.cmp_ceiling_stop", on_click=state.stop_job,
                          args=(state.CEILINGS_KEY, "ceiling"), disabled=not state.may_stop(ceilings),
                          help="stop after the search step in progress; finished ceilings stay in the cache")
            elif missing:
                if ceilings is not None and ceilings.status == "stopped":
                    st.warning(f"The class-ceiling search was stopped; {len(ceilings.results)} finished and are "
                               "cached.")
                elif ceilings is not None and ceilings.status == "failed":
                    st.error(f"The class ceilings could not be estimated: {state.md(ceilings.message)}")
                unique = list({c.model_dump_json(): c for c in missing}.values())
                st.button(f"Estimate the class ceilings ({len(unique)})", key="btn.cmp_ceiling", help=panels.CEILING_HELP,
                          on_click=lambda: state.start_job(state.CEILINGS_KEY, runs.CeilingJob(
                              configs=unique, cache_dir=str(default_cache_dir()))))
            st.caption("Class ceiling: the best mean return per participant the design's parameter space reaches from "
                       "the MRT prior; class bound: the study average if every participant after the Sobol round got "
                       "it; share of bound: how much of that the design's study average reached.")
            d1, d2, _ = st.columns([1, 1, 3])
            d1.download_button("Table (CSV)", table.to_csv(index=False).encode("utf-8"), file_name="comparison.csv",
                               mime="text/csv", key="dl.cmp.csv")
            d2.download_button("Report (HTML)", report_html(table, fig, job.combos, gain_series(job.results)).encode(
                "utf-8"),
                               file_name="comparison.html", mime="text/html", key="dl.cmp.html",
                               help="the table, the chart and the exact configs in one file that opens offline")


# ----------------------------------------------------------------------------- toy MDPs
TOY_TEXT = {
    1: "MDP 1: alternating between the two actions is optimal; TS, BOTS and Q-learning should all reach it.",
    2: "MDP 2: the optimum first takes a small reward, then the large one; TS fails, BOTS and Q-learning reach it "
       "(100 of the optimum's 109 is the best a policy that ignores the day can do: 92%).",
    3: "MDP 3: the best action depends on the start state; state-independent biases cannot express it, so TS and "
       "BOTS fail while Q-learning succeeds (100 of 109, 92%, is the best a policy that ignores the day can do).",
}


def _toy_start() -> None:
    n, e, r, s, q = (st.session_state.get(k) for k in ("toy.mdp", "toy.episodes", "toy.reps", "toy.seed", "toy.q_decay"))
    try:
        settings = ToyDemoSettings(episodes=int(e), repetitions=int(r), seed=int(s),
                                   q_learning=QLearningConfig(epsilon_decay_rate=float(q)))
    except ConfigError as exc:
        st.session_state["_toy_problem"] = "; ".join(exc.problems)
        return
    st.session_state.pop("_toy_problem", None)
    state.start_job(state.TOY_KEY, runs.ToyJob(number=int(n), settings=settings))


def _toy_stop() -> None:
    state.stop_job(state.TOY_KEY, "toy")


def _reach(fraction: float) -> str:
    if fraction >= 0.99:
        return "reaches the optimum"
    if fraction >= 0.9:
        return f"comes close ({fraction:.0%} of it)"
    return f"stays well below ({fraction:.0%} of it)"


with tab_toy:
    st.markdown("Three deterministic two-action MDPs (episode length 100) show where TS, BOTS and tabular Q-learning "
                "can and cannot find the optimum (docs/method.md §7).")
    c1, c2, c3, c4, c5 = st.columns(5)
    with c1:
        st.selectbox("MDP", [1, 2, 3], key="toy.mdp", format_func=lambda n: f"MDP {n}")
    with c2:
        st.number_input("Episodes", key="toy.episodes", step=1, help="episodes per method (5..100000)")
    with c3:
        st.number_input("Repetitions", key="toy.reps", step=1)
    with c4:
        st.number_input("Seed", key="toy.seed", step=1)
    with c5:
        st.number_input("Q-learning ε decay", key="toy.q_decay", step=0.01, format="%.3f",
                        help="per episode: ε = 0.01 + 0.99·exp(-rate·episode). Default 0.02; the paper's 0.1 "
                             "often locks MDP 3 into the myopic policy before its value has propagated.")
    st.caption(TOY_TEXT[st.session_state["toy.mdp"]])
    toy = state.job_of(state.TOY_KEY, "toy")
    toy_running = toy is not None and toy.running
    t1, t2, _ = st.columns([2, 1, 5])
    t1.button("Run toy MDP", key="btn.toy_run", type="primary", on_click=_toy_start, disabled=toy_running)
    t2.button("Stop", key="btn.toy_stop", on_click=_toy_stop, disabled=not toy_running or not state.may_stop(toy),
              help="stop after the episode in progress (a stopped run shows no result)")
    problem = st.session_state.get("_toy_problem")
    if problem:
        st.error(state.md(problem))
    if toy_running:
        panels.job_progress(state.TOY_KEY, "toy",
                            lambda j: f"MDP {j.number}: {j.detail} (BOTS episodes; TS and Q-learning are quick)")
    elif toy is not None and toy.status == "stopped":
        st.warning(f"The toy-MDP run was stopped after {toy.done} of {toy.total} episodes.")
    elif toy is not None and toy.status == "failed":
        st.error(state.md(toy.message))
    elif toy is not None and toy.result is not None:
        res = toy.result
        summ = res.summary()
        st.plotly_chart(charts.toy_curves(res.curves, res.optimal,
                                          f"MDP {res.mdp}: mean return per episode ({summ['reps']} repetitions)"),
                        key="chart.toy.curves")
        rows = [{"method": charts.TOY_LABELS.get(k, k), "score": v["mean"], "SE": v["se"],
                 "share of optimal": v["fraction_of_optimal"], "episodes as run": v["as_run_mean"],
                 "as-run SE": v["as_run_se"]} for k, v in summ["methods"].items()]
        st.dataframe(pd.DataFrame(rows), hide_index=True, key="df.toy.summary",
                     column_config={"score": NUMBER(format="%.1f"), "SE": NUMBER(format="%.1f"),
                                    "share of optimal": NUMBER(format="percent"),
                                    "episodes as run": NUMBER(format="%.1f"), "as-run SE": NUMBER(format="%.1f")})
        verdicts = "; ".join(f"{charts.TOY_LABELS[k]} {_reach(summ['methods'][k]['fraction_of_optimal'])}"
                             for k in TOY_METHODS)
        st.caption(f"Optimal return {format_number(summ['optimal'])}: {verdicts}. Score: the mean return over the last "
                   "20% of episodes of the policy each method has learned by then (TS its carried posterior, BOTS its "
                   "recommended bias, Q-learning its greedy policy); 'episodes as run' are the returns of the episodes "
                   f"actually run, exploration included. ({toy.seconds:.1f} s)")
