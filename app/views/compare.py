"""Compare: BOTS variants and every baseline across presets and schedules, cached on disk; the toy MDPs."""

from __future__ import annotations

import time

import pandas as pd
import streamlit as st

from app import charts, state
from bots_engine.baselines.q_learning import QLearningConfig
from bots_engine.config import ConfigError
from bots_engine.export.cache import cache_path, cached_summary, default_cache_dir, load_cached_summary
from bots_engine.methods import METHOD_NAMES, get_method
from bots_engine.study.summary import StudySummary, format_percent

CURRENT = "current design (Design & simulate page)"
CMP_KEY = "compare_job"
TOY_KEY = "toy_result"

st.title("Compare methods and schedules")
st.caption("Run several designs and methods under the same participants and rounds, with repeated simulated studies. "
           "Every result is stored on disk, so nothing is ever computed twice.")

state.init_defaults({"cmp.presets": [state.DEFAULT_PRESET], "cmp.methods": ["turbo-qei", "ts-fixed"], "cmp.reps": 3,
                     "toy.mdp": 2, "toy.episodes": 50, "toy.reps": 2, "toy.seed": 0,
                     "toy.q_decay": QLearningConfig().epsilon_decay_rate})
tab_cmp, tab_toy = st.tabs(["Methods & schedules", "Toy MDPs"])


# ----------------------------------------------------------------------------- jobs
def _jobs() -> tuple[list[dict], list[str]]:
    """(label, method, config) of every selected combination, and the problems met building them."""
    sources = list(st.session_state.get("cmp.presets", []))
    methods = list(st.session_state.get("cmp.methods", []))
    reps = st.session_state.get("cmp.reps")
    jobs, problems = [], []
    if not sources:
        problems.append("choose at least one design (a preset or the current design)")
    if not methods:
        problems.append("choose at least one method")
    if not isinstance(reps, int) or not 1 <= reps <= 1000:
        problems.append(f"repetitions: must be a whole number in 1..1000, got {reps!r}")
    if problems:
        return [], problems
    for src in sources:
        try:
            base = state.design_config() if src == CURRENT else state.preset_config(src)
        except ConfigError as exc:
            problems.append(f"{src}: " + "; ".join(exc.problems))
            continue
        for m in methods:
            try:
                cfg = base.with_overrides(optimiser={"method": m}, repetitions=reps)
            except ConfigError as exc:
                problems.append(f"{src} with {m}: " + "; ".join(exc.problems))
                continue
            jobs.append({"source": "current design" if src == CURRENT else src.removesuffix(".toml"), "method": m,
                         "config": cfg, "reps": reps})
    return jobs, problems


def _start() -> None:
    jobs, problems = _jobs()
    if problems:
        st.session_state["cmp.problems_shown"] = problems
        return
    st.session_state[CMP_KEY] = {"jobs": jobs, "results": [], "status": "running", "message": "",
                                 "started": time.time(), "cache_dir": str(default_cache_dir())}


def _stop() -> None:
    job = st.session_state.get(CMP_KEY)
    if job and job["status"] == "running":
        job["status"] = "stopped"


def _row(job: dict, s: StudySummary, cached: bool) -> dict:
    return {"design": job["source"], "schedule": s.schedule, "rounds": job["config"].schedule.num_rounds,
            "method": s.label, "reps": s.reps,
            "study-average return": s.study_average_return.format(),
            "recommended-parameter return": s.recommended_return.format(),
            "disengagement": format_percent(s.disengagement_rate.mean),
            "wall time (s)": round(float(s.wall_seconds), 2), "source": "cached" if cached else "computed",
            "_mean": s.study_average_return.mean, "_se": s.study_average_return.se, "_optimal": s.optimal_return}


def _continue(job: dict) -> None:
    holder = st.empty()
    with holder.container(border=True):
        bar = st.progress(len(job["results"]) / len(job["jobs"]), text="starting")
        line = st.empty()
    while job["status"] == "running" and len(job["results"]) < len(job["jobs"]):
        k = len(job["results"])
        j = job["jobs"][k]
        cached = load_cached_summary(j["config"], j["reps"], job["cache_dir"]) is not None
        line.markdown(f"{k + 1}/{len(job['jobs'])}: **{j['source']}** with **{j['method']}**, {j['reps']} repetitions"
                      + (" (from the cache)" if cached else " ..."))
        def progress(res, j=j, k=k) -> None:
            line.markdown(f"{k + 1}/{len(job['jobs'])}: **{j['source']}** with **{j['method']}**: repetition "
                          f"{res.repetition + 1} of {j['reps']} done")

        try:
            summary = cached_summary(j["config"], j["reps"], job["cache_dir"], workers=1, on_done=progress)
        except Exception as exc:
            job["status"], job["message"] = "failed", f"{j['source']} with {j['method']}: {state.one_line(exc)}"
            break
        job["results"].append(_row(j, summary, cached))
        bar.progress(len(job["results"]) / len(job["jobs"]), text=f"{len(job['results'])} of {len(job['jobs'])} done")
    if job["status"] == "running":
        job["status"] = "finished"
    holder.empty()
    st.rerun()  # redraw the buttons with the finished state


with tab_cmp:
    names = state.preset_names()
    c1, c2 = st.columns([3, 2])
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
        st.number_input("Repetitions", key="cmp.reps", step=1,
                        help="independent simulated studies per design and method (the paper uses 10)")
    jobs, problems = _jobs()
    cached_n = sum(cache_path(j["config"], j["reps"]).exists() for j in jobs)
    job = st.session_state.get(CMP_KEY)
    running = bool(job) and job["status"] == "running"
    b1, b2, _ = st.columns([2, 1, 5])
    with b1:
        st.button("Run comparison", key="btn.cmp_run", type="primary", on_click=_start,
                  disabled=bool(problems) or running)
    with b2:
        st.button("Stop", key="btn.cmp_stop", on_click=_stop, disabled=not running,
                  help="stop after the design and method in progress")
    if problems:
        for p in problems:
            st.error(p)
    else:
        st.caption(f"{len(jobs)} combination{'s' if len(jobs) != 1 else ''}, {cached_n} already in the cache "
                   f"({default_cache_dir()}; set BOTS_CACHE_DIR to use another folder).")
    if running:
        _continue(job)
    job = st.session_state.get(CMP_KEY)
    if job and job["results"]:
        if job["status"] == "stopped":
            st.warning(f"Stopped after {len(job['results'])} of {len(job['jobs'])} combinations; Run continues from the "
                       "cache.")
        elif job["status"] == "failed":
            st.error(job["message"])
        rows = job["results"]
        n_cached = sum(r["source"] == "cached" for r in rows)
        st.success(f"{len(rows)} result{'s' if len(rows) != 1 else ''}: {n_cached} cached, "
                   f"{len(rows) - n_cached} computed now.")
        table = pd.DataFrame(rows).drop(columns=["_mean", "_se", "_optimal", "rounds"])
        st.dataframe(table, hide_index=True, key="df.cmp.table")
        optimal = next((r["_optimal"] for r in rows if r["_optimal"] is not None), None)
        pairs = [(r["method"], r["schedule"]) for r in rows]
        by_design = len(set(pairs)) < len(pairs)  # one schedule from two designs: one line per design and method
        points = [{"method": r["method"] + (f" [{r['design']}]" if by_design else ""), "schedule": r["schedule"],
                   "rounds": r["rounds"], "mean": r["_mean"], "se": r["_se"]} for r in rows]
        st.plotly_chart(charts.schedule_comparison(points, optimal), key="chart.cmp.schedules")
        st.caption("As in the paper's Figure 1: schedules ordered by their number of rounds; bands are ± 1 standard "
                   "error over repetitions; the green line is the optimal ceiling of the dynamics.")
    elif job and job["status"] == "failed":
        st.error(job["message"])


# ----------------------------------------------------------------------------- toy MDPs
@st.cache_data(show_spinner=False, max_entries=32)
def _toy(number: int, episodes: int, reps: int, seed: int, q_decay: float):
    from bots_engine.simulation.toy_mdp_demo import ToyDemoSettings, toy_mdp_demo

    settings = ToyDemoSettings(episodes=episodes, repetitions=reps, seed=seed,
                               q_learning=QLearningConfig(epsilon_decay_rate=q_decay))
    return toy_mdp_demo(number, settings, workers=1)


TOY_TEXT = {
    1: "MDP 1: alternating between the two actions is optimal; TS, BOTS and Q-learning should all reach it.",
    2: "MDP 2: the optimum first takes a small reward, then the large one; TS fails, BOTS and Q-learning reach it.",
    3: "MDP 3: the best action depends on the start state; state-independent biases cannot express it, so TS and "
       "BOTS fail while Q-learning succeeds.",
}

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
    if st.button("Run toy MDP", key="btn.toy_run", type="primary"):
        n, e, r, s, q = (st.session_state[k] for k in ("toy.mdp", "toy.episodes", "toy.reps", "toy.seed", "toy.q_decay"))
        with st.spinner(f"Running MDP {n}: {e} episodes x {r} repetition(s) of TS, BOTS and Q-learning ..."):
            try:
                t0 = time.perf_counter()
                st.session_state[TOY_KEY] = {"result": _toy(int(n), int(e), int(r), int(s), float(q)),
                                             "seconds": time.perf_counter() - t0}
            except ConfigError as exc:
                st.session_state[TOY_KEY] = {"error": "; ".join(exc.problems)}
            except Exception as exc:
                st.session_state[TOY_KEY] = {"error": state.one_line(exc)}
    toy = st.session_state.get(TOY_KEY)
    if toy and "error" in toy:
        st.error(toy["error"])
    elif toy:
        res = toy["result"]
        summ = res.summary()
        st.plotly_chart(charts.toy_curves(res.curves, res.optimal,
                                          f"MDP {res.mdp}: mean return per episode ({summ['reps']} repetitions)"),
                        key="chart.toy.curves")
        rows = [{"method": charts.TOY_LABELS.get(k, k), "score (mean ± SE)": f"{v['mean']:,.1f} ± {v['se']:,.1f}",
                 "% of optimal": f"{v['fraction_of_optimal']:.0%}",
                 "episodes as run (mean ± SE)": f"{v['behaviour_mean']:,.1f} ± {v['behaviour_se']:,.1f}"}
                for k, v in summ["methods"].items()]
        st.dataframe(pd.DataFrame(rows), hide_index=True, key="df.toy.summary")
        st.caption(f"Optimal return {summ['optimal']:,.1f}. Score: {summ['score']}. ({toy['seconds']:.1f} s)")
