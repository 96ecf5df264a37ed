"""Design & simulate: every part of a study config, validated by the engine, run round by round."""

from __future__ import annotations

import time

import numpy as np
import pandas as pd
import streamlit as st

from app import charts, form, panels, state
from bots_engine.export import views as V
from bots_engine.methods import get_method
from bots_engine.simulation import run_study
from bots_engine.study.summary import format_number, format_percent, summarise

st.title("Design & simulate a study")
st.caption("Set up a multi-round study, check it, and simulate it: every round's cohort is simulated with the JITAI "
           "model, the GP and trust region are updated, and the next round is proposed - as in a real study.")

form.ensure_form_state(state.preset_config(state.DEFAULT_PRESET))


def _load_preset() -> None:
    name = st.session_state.get("design.preset")
    try:
        form.load_config_into_form(state.preset_config(name))
        st.session_state["_preset_message"] = ("ok", f"Loaded preset {name}.")
    except Exception as exc:  # a broken preset file: say why, keep the form as it was
        st.session_state["_preset_message"] = ("error", f"Preset {name}: {state.one_line(exc)}")


c1, c2, c3 = st.columns([3, 1, 3])
with c1:
    st.selectbox("Preset", state.preset_names(), key="design.preset",
                 help="ready-made designs from the presets/ folder: the paper's default and the Figure-1 schedules")
with c2:
    st.write("")
    st.button("Load preset", key="btn.load_preset", on_click=_load_preset, help="fill the whole form from the preset")
with c3:
    msg = st.session_state.pop("_preset_message", None)
    if msg:
        (st.success if msg[0] == "ok" else st.error)(msg[1])

form.render_form()
config, problems = form.build_config()
state.set_design(config, problems)

st.subheader("Check")
if problems:
    st.error(f"The design is not valid ({len(problems)} problem{'s' if len(problems) > 1 else ''}); fix "
             f"{'them' if len(problems) > 1 else 'it'} to run:")
    for p in problems:
        st.error(p)
else:
    s = config.schedule
    st.success(f"Valid design: {get_method(config.optimiser.method).label}, "
               f"{s.num_rounds} rounds ({s.label}), {s.total_participants} participants, {s.episode_length}-day "
               f"episodes, {config.repetitions} repetition{'s' if config.repetitions > 1 else ''}.")


# ----------------------------------------------------------------------------- run controls
def _start() -> None:
    cfg, errs = form.build_config()
    if cfg is not None:
        state.start_run(cfg)


run = state.current_run()
running = run is not None and run.status == "running"
b1, b2, b3, _ = st.columns([2, 1, 1, 4])
with b1:
    st.button("Run simulated study", key="btn.run", type="primary", on_click=_start, disabled=bool(problems) or running,
              help="simulate the study round by round; the results stay when you stop it or switch pages")
with b2:
    st.button("Stop", key="btn.stop", on_click=state.stop_run, disabled=not running,
              help="stop after the round (or repetition) in progress; finished rounds are kept")
with b3:
    st.button("Clear results", key="btn.clear", on_click=state.clear_run, disabled=run is None or running)


def _status_line(run: state.DesignRun, res) -> str:
    return (f"Round {res.round_index + 1}/{run.num_rounds} ({charts.PHASE_LABELS.get(res.phase, res.phase)}, "
            f"{res.proposal.size} participants): mean return {res.mean_return:,.1f}, study average so far "
            f"{res.cumulative_mean_return:,.1f} - elapsed {run.elapsed:,.1f} s")


def _fail(run: state.DesignRun, exc: BaseException, where: str | None = None) -> None:
    text = state.one_line(exc)
    run.status, run.message, run.finished_at = "failed", text if where is None else f"{where}: {text}", time.time()


def _continue(run: state.DesignRun) -> None:
    """Advance the run to its end; every finished round is already stored in session state when the UI updates.

    Streamlit interrupts this loop whenever the user clicks anything; the next run of the page picks it
    up where it stopped (the SteppedStudy keeps its place), unless Stop was clicked.
    """
    holder = st.empty()
    with holder.container(border=True):
        title = st.empty()
        total = run.num_rounds + max(0, run.reps - 1)
        bar = st.progress(min(1.0, (run.rounds_done + len(run.rep_results)) / total), text=run.label())
        line = st.empty()
        live = st.empty()
    title.markdown(f"**Simulating {run.config.name}** - {run.label()}")
    while run.status == "running" and not run.stepper.done:
        try:
            res = run.stepper.step()
        except Exception as exc:
            _fail(run, exc)
            break
        title.markdown(f"**Simulating {run.config.name}** - {run.label()}")
        bar.progress(min(1.0, run.rounds_done / total), text=f"round {run.rounds_done} of {run.num_rounds} done")
        line.markdown(_status_line(run, res))
        vs = V.round_views(run.rounds)
        live.plotly_chart(charts.returns_by_round([v.round_index for v in vs], [v.mean_return for v in vs], None,
                                                  V.cumulative_average(vs), [v.phase for v in vs],
                                                  title="Mean return per round (live)"))
    if run.status == "running" and run.stepper.done and run.stepper.result is None:
        line.markdown("Scoring the recommended parameters on fresh simulated participants and running the TS "
                      "baselines for reference ...")
        try:
            run.stepper.finish()  # kept in run.stepper.result
            final_gp = run.stepper.final_gp()
            references = state.baseline_levels(run.config)
            optimal = state.optimal_for(run.config)
        except Exception as exc:
            _fail(run, exc, "scoring the recommendation")
        else:
            run.final_gp, run.references, run.optimal = final_gp, references, optimal
    while run.status == "running" and len(run.rep_results) < run.reps - 1:
        r = len(run.rep_results) + 1
        title.markdown(f"**Simulating {run.config.name}** - {run.label()}")
        line.markdown(f"Repetition {r + 1} of {run.reps} (repetition 0 ran round by round) - elapsed "
                      f"{run.elapsed:,.1f} s")
        try:
            res = run_study(run.config, r)
        except Exception as exc:
            _fail(run, exc, f"repetition {r}")
            break
        run.rep_results.append(res)
        bar.progress(min(1.0, (run.num_rounds + len(run.rep_results)) / total),
                     text=f"repetition {len(run.rep_results) + 1} of {run.reps} done")
    if run.status == "running":
        if run.reps > 1:
            run.summary = summarise(run.config, [run.stepper.result, *run.rep_results], run.elapsed)
        run.status, run.finished_at = "finished", time.time()
    holder.empty()
    st.rerun()  # redraw the page (buttons included) with the finished state


if running:
    _continue(run)


# ----------------------------------------------------------------------------- results
def _participants_tab(run: state.DesignRun) -> None:
    rounds = run.rounds
    c1, c2 = st.columns(2)
    state.valid_choice("design.part_round", [r.round_index for r in rounds])
    with c1:
        ri = st.selectbox("Round", [r.round_index for r in rounds], key="design.part_round",
                          format_func=lambda i: f"round {i} ({charts.PHASE_LABELS.get(rounds[i].phase, rounds[i].phase)})")
    res = rounds[ri]
    slots = [int(s) for s in res.proposal.slots]
    state.valid_choice(f"design.part_who.{ri}", ["whole cohort", *slots])
    with c2:
        who = st.selectbox("Participant", ["whole cohort", *slots], key=f"design.part_who.{ri}",
                           help="participant slot numbers run through the study (0 = the first MRT participant)")
    t = res.trajectory
    threshold = run.config.dynamics.disengagement_threshold
    if who == "whole cohort":
        fig = charts.cohort_days(t.actions, t.habituation, t.disengagement, t.rewards, t.present,
                                 f"Round {ri}: all {res.proposal.size} participants by day", threshold)
    else:
        b = slots.index(who)
        days = np.nonzero(t.present[b])[0]
        gone = bool(t.disengaged[b])
        fig = charts.participant_days(days, t.actions[b, days], t.habituation[b, days], t.disengagement[b, days],
                                      t.rewards[b, days], f"Participant {who} (round {ri}): return {t.returns[b]:,.1f}"
                                      + (f", disengaged on day {days[-1]}" if gone else ""), threshold)
        if res.proposal.values is not None:
            names = V.space_of(run.config).names
            st.caption("Parameters: " + ", ".join(f"{n} = {v:.3g}" for n, v in zip(names, res.proposal.values[b])))
    st.plotly_chart(fig, key="chart.design.participants")


def _repetitions_tab(run: state.DesignRun) -> None:
    if run.reps == 1:
        st.info("One repetition was run. Set Repetitions above 1 to see the mean and standard error over independent "
                "simulated studies.")
        return
    results = [r for r in [run.stepper.result, *run.rep_results] if r is not None]
    rows = [{"repetition": r.repetition, "study-average return": r.metrics["study_average_return"],
             "recommended-parameter return": r.recommended_return,
             "final-round return": r.metrics["final_round_return"],
             "disengagement rate": r.metrics["disengagement_rate"], "seconds": r.wall_seconds} for r in results]
    if run.summary is not None:
        s = run.summary
        cols = st.columns(4)
        panels.summary_metrics(cols, [
            ("Study-average return (mean ± SE)", s.study_average_return.format(), f"over {s.reps} repetitions"),
            ("Recommended-parameter return", s.recommended_return.format(), None),
            ("Final-round return", s.final_round_return.format(), None),
            ("Disengagement rate", format_percent(s.disengagement_rate.mean), None)])
    else:
        st.warning(f"{len(results)} of {run.reps} repetitions finished; the summary needs all of them.")
    st.dataframe(pd.DataFrame(rows), hide_index=True, key="df.design.reps")


if run is not None:
    st.subheader("Results")
    label = run.label()
    if run.status == "finished":
        st.success(f"Simulated study {label}.")
    elif run.status == "stopped":
        st.warning(f"Simulated study {label}. The finished rounds are kept below; Run starts a new study.")
    elif run.status == "failed":
        st.error(f"The simulated study {label}. The rounds finished before are kept below.")
    if config is not None and run.config != config:
        st.info(f"These results are for the design as it was when Run was clicked ({run.config.optimiser.method}, "
                f"{run.config.schedule.label}); the form has changed since.")
    if run.rounds:
        partial = run.stepper.partial_result()
        m = partial.metrics
        result = run.stepper.result
        many = run.reps > 1
        cols = [*st.columns(3), *st.columns(3)]
        panels.summary_metrics(cols, [
            ("Study-average return" + (" (repetition 0)" if many else ""), format_number(m["study_average_return"]),
             "mean return over every participant of the study so far, MRT and Sobol included"),
            ("Final-round mean return", format_number(m["final_round_return"]), "mean return of the last round run"),
            ("Recommended-parameter return", format_number(result.recommended_return) if result else "n/a",
             "mean return of the final recommendation on fresh simulated participants (after the last round)"),
            ("Disengagement rate", f"{m['disengagement_rate']:.1%}", "share of participants who left the study"),
            ("Optimal ceiling", format_number(run.optimal if result else state.optimal_for(run.config)),
             "exact optimum of these dynamics with C observed (n/a where not defined)"),
            ("Wall time", f"{run.elapsed:,.1f} s", "from Run to the end (or to now)"),
        ])
        if result is not None and result.recommendation is not None and result.recommendation.gp_mean is not None:
            names = V.space_of(run.config).names
            rec = result.recommendation
            st.caption("Recommended parameters: " + ", ".join(f"{n} = {v:.3g}" for n, v in zip(names, rec.values))
                       + f" (GP mean {rec.gp_mean:,.1f} ± {1.96 * rec.gp_sd:,.1f})")
        views = V.round_views(run.rounds)
        tabs = st.tabs(["Returns", "GP posterior", "Trust region", "Proposed parameters", "Participants",
                        "Distributions", "Repetitions"])
        with tabs[0]:
            panels.returns_chart(views, run.references, run.optimal if result else state.optimal_for(run.config),
                                 "design")
        with tabs[1]:
            panels.gp_section(run.config, views, "design", run.final_gp)
        with tabs[2]:
            panels.trust_region_section(run.config, views, "design")
        with tabs[3]:
            panels.proposals_chart(run.config, views, "design")
        with tabs[4]:
            _participants_tab(run)
        with tabs[5]:
            panels.distributions_chart(views, "design")
        with tabs[6]:
            _repetitions_tab(run)
        if get_method(run.config.optimiser.method).family == "rl" and result is not None:
            st.caption("Deep-RL baselines: the 'recommended' return is the frozen final agent on fresh participants.")
    else:
        st.info("No round finished before the run ended.")
