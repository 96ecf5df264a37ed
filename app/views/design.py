"""Design & simulate: every part of a study config, validated by the engine, simulated round by round.

The simulated study runs as a background job on the server (:class:`app.runs.DesignRun`): it goes
on while the user looks at other pages, a reload finds it again through ``?run=`` in the URL, and
the design itself lives in the URL too (``?design=``), so a reload or a shared link reopens it.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import streamlit as st

from app import form, jobs, panels, push, runs, state
from bots_engine.common import slug
from bots_engine.config import ConfigError, StudyConfig
from bots_engine.export import charts, units
from bots_engine.export import views as V
from bots_engine.export.verdict import format_probability
from bots_engine.methods import get_method
from bots_engine.study.summary import format_number, format_percent

st.title("Design & simulate a study")
st.caption("Set up a multi-round study, check it, and simulate it: every round's cohort is simulated with the JITAI "
           "model, the GP and trust region are updated, and the next round is proposed - as in a real study. "
           "Returns are a participant's total daily step count over the episode, in the model's units (a real unit "
           "and its scale can be set on the Dynamics tab).")

# the messages shown once sit in slots drawn on every run: the form below them keeps its place, so the browser
# does not draw it anew (under new ids) on the run after a message
link_problem, link_slot = st.session_state.pop(state.LINK_PROBLEM_KEY, None), st.empty()
if link_problem:
    link_slot.warning(state.md(link_problem))


def _load_preset() -> None:
    name = st.session_state.get("design.preset")
    try:
        form.load_config_into_form(state.preset_config(name))
        st.session_state["_preset_message"] = ("ok", f"Loaded preset {name}.")
    except Exception as exc:  # a broken preset file: say why, keep the form as it was
        st.session_state["_preset_message"] = ("error", f"Preset {name}: {state.one_line(exc)}")


def _load_upload() -> None:
    up = st.session_state.get("upload.design")
    if up is None:
        st.session_state["_preset_message"] = ("error", "Choose a design file (TOML) to open first.")
        return
    try:
        form.load_config_into_form(StudyConfig.from_toml_text(up.getvalue(), up.name))
        st.session_state["_preset_message"] = ("ok", f"Opened the design {up.name}.")
    except ConfigError as exc:
        st.session_state["_preset_message"] = ("error", "The design was not opened (the form is unchanged): "
                                               + "; ".join(exc.problems))


c1, c2, c3 = st.columns([3, 3, 2])
with c1:
    st.selectbox("Preset", state.preset_names(), key="design.preset",
                 help="ready-made designs from the presets/ folder: the paper's default and the Figure-1 schedules")
    st.button("Load preset", key="btn.load_preset", on_click=_load_preset, help="fill the whole form from the preset")
with c2:
    st.file_uploader("Open a design (TOML)", type=["toml"], key="upload.design",
                     help="a design saved from this page or the Study plan page, or any config `bots run` takes")
    st.button("Open the uploaded design", key="btn.load_upload", on_click=_load_upload)
msg, msg_slot = st.session_state.pop("_preset_message", None), st.empty()
if msg:
    (msg_slot.success if msg[0] == "ok" else msg_slot.error)(state.md(msg[1]))

form.render_form()
config, problems = form.build_config()
state.set_design(config, problems)
# the address bar follows the form at once, not at the end of this run: a reload (or a click that
# interrupts this run) must reopen the design the form shows
form.keep_design_in_url(state.design_config())

with c3:
    shown = config or state.design_config()
    st.download_button("Save this design (TOML)", shown.to_toml().encode("utf-8"), key="dl.design.toml",
                       file_name=f"{slug(shown.name)}.toml",
                       mime="application/toml", help="the whole design; Open it here again, or run it with `bots run`")
    st.caption("Share or bookmark this design: the address bar holds it (reopening the link restores the form).")

st.subheader("Check")
if problems:
    st.error(f"The design is not valid ({len(problems)} problem{'s' if len(problems) > 1 else ''}); fix "
             f"{'them' if len(problems) > 1 else 'it'} to run:")
    for p in problems:
        st.error(state.md(form.readable(p)))
else:
    s = config.schedule
    st.success(f"Valid design: {get_method(config.optimiser.method).label}, "
               f"{s.num_rounds} rounds ({s.label}), {s.total_participants} participants, {s.episode_length}-day "
               f"episodes, {config.repetitions} repetition{'s' if config.repetitions > 1 else ''}.")


# ----------------------------------------------------------------------------- run controls
def _start() -> None:
    cfg, _ = form.build_config()
    if cfg is not None:
        state.start_run(cfg)
        form.keep_design_in_url(cfg)  # with the run's id: a reload finds the run and the design it ran


run = state.current_run()
if run is None and st.session_state.get(state.RUN_KEY) is None and state.RUN_KEY in st.query_params:
    st.warning(f"The simulated study {st.query_params[state.RUN_KEY]!r} of this link is no longer on this server "
               "(it was restarted): run the design again.")
running = run is not None and run.running
b1, b2, b3, b4 = st.columns([2, 1, 1, 4])
with b1:
    st.button("Run simulated study", key="btn.run", type="primary", on_click=_start, disabled=bool(problems) or running,
              help="simulate the study round by round on the server; it goes on while you look at other pages, and a "
                   "reload of the page finds it again")
with b2:
    st.button("Stop", key="btn.stop", on_click=state.stop_run, disabled=not running or not state.may_stop(run),
              help="stop after the round (or repetition) in progress; finished rounds are kept")
with b3:
    st.button("Clear results", key="btn.clear", on_click=state.clear_run, disabled=run is None or running)
with b4:
    if config is not None and not running:
        paired = "" if config.optimiser.method == runs.REFERENCE else ", each paired with a TS(Update) run"
        st.caption(f"Takes about {jobs.format_duration(runs.design_run_seconds(config))} on this machine "
                   f"({config.repetitions} repetition{'s' if config.repetitions > 1 else ''}{paired}, and the TS "
                   "baselines)" + ("; the server's first run also loads the engine in its worker processes, about 5 "
                                   "s more." if not runs.pace_measured() else "; measured on this server's last runs."))


def _status_line(run: runs.DesignRun) -> str:
    rounds = run.rounds
    if not rounds:
        return f"{run.detail} - elapsed {run.elapsed:,.1f} s"
    res = rounds[-1]
    return (f"Round {res.round_index} finished ({charts.PHASE_LABELS.get(res.phase, res.phase)}, {res.proposal.size} "
            f"participants): mean return {format_number(res.mean_return)}, study average so far "
            f"{format_number(res.cumulative_mean_return)} - now {run.detail} - elapsed {run.elapsed:,.1f} s")


def _progress() -> None:
    """A fragment, redrawn when the run changes (``app/push.py``); when it has ended, the whole page is drawn again."""
    run = state.current_run()
    if run is None or not run.running:
        st.rerun()
    push.watch(run)
    with st.container(border=True, key="design-progress"):  # (the key: a class a browser can find it by)
        st.markdown(f"**Simulating {state.md(run.config.name)}** - {run.label()}")
        if not state.may_stop(run):
            st.caption(state.READ_ONLY_NOTE)
        st.progress(run.fraction, text=f"{run.done} of {run.total} steps (rounds, then repetitions)"
                    + (f" - about {jobs.format_duration(run.eta_seconds())} left" if run.eta_seconds() else ""))
        st.markdown(_status_line(run))
        live = ("live chart", len(run.rounds))  # built once per finished round, not on every redraw
        if run.rounds and live not in run.downloads:
            vs = V.round_views(run.rounds)
            run.downloads = {k: v for k, v in run.downloads.items() if not (isinstance(k, tuple) and k[0] == live[0])}
            run.downloads[live] = charts.returns_by_round([v.round_index for v in vs], [v.mean_return for v in vs],
                                                          None, V.cumulative_average(vs), [v.phase for v in vs],
                                                          title="Mean return per round (live)")
        if live in run.downloads:
            st.plotly_chart(run.downloads[live], key="chart.design.live")


if running:
    st.fragment(_progress, run_every=push.every(run))()


# ----------------------------------------------------------------------------- results
RESULT_TABS = ["Returns", "GP posterior", "Trust region", "Proposed parameters", "Participants", "Distributions",
               "Repetitions"]
RESULT_TABS_KEY = "design.results_tab"  # the open tab (its label), kept in the session


def _participants_tab(run: runs.DesignRun) -> None:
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
                                      t.rewards[b, days], f"Participant {who} (round {ri}): return "
                                      f"{format_number(t.returns[b])}"
                                      + (f", disengaged on day {days[-1]}" if gone else ""), threshold)
        if res.proposal.values is not None:
            labels = V.space_of(run.config).labels
            st.caption("Parameters: " + ", ".join(f"{n} = {v:.3g}" for n, v in zip(labels, res.proposal.values[b])))
    st.plotly_chart(fig, key="chart.design.participants")


def _repetitions_tab(run: runs.DesignRun) -> None:
    if run.reps == 1:
        st.info("One repetition was run. Set Repetitions above 1 to see the mean, standard error and 95% interval over "
                "independent simulated studies.")
        return
    results = [r for r in [run.result, *run.rep_results] if r is not None]
    rows = [{"repetition": r.repetition, "study-average return": r.metrics["study_average_return"],
             "recommended-parameter return": r.recommended_return,
             "final-round return": r.metrics["final_round_return"],
             "disengagement rate": r.metrics["disengagement_rate"], "seconds": r.wall_seconds} for r in results]
    if run.summary is not None:
        s = run.summary
        ci = s.study_average_return.ci95
        cols = st.columns(4)
        panels.summary_metrics(cols, [
            ("Study-average return (mean ± SE)", s.study_average_return.format(),
             f"over {s.reps} repetitions; 95% interval of the mean [{format_number(ci[0])}, {format_number(ci[1])}] "
             "(Student's t)" if ci else f"over {s.reps} repetitions"),
            ("Recommended-parameter return", s.recommended_return.format(), None),
            ("Final-round return", s.final_round_return.format(), None),
            ("Disengagement rate", format_percent(s.disengagement_rate.mean), None)])
    else:
        st.warning(f"{len(results)} of {run.reps} repetitions finished; the summary needs all of them.")
    v = run.verdict(float(st.session_state.get("design.margin") or 0.0),
                    float(st.session_state.get("design.half_width") or 0.0) or None)
    if v is not None and v.n > 1:
        st.plotly_chart(charts.gain_convergence({v.design: v.convergence()}, v.margin,
                                                title="The paired gain over TS(Update) as repetitions accumulate"),
                        key="chart.design.convergence")
        for r, ref in zip(rows, run.reference_returns):
            r["TS(Update), same repetition"] = ref
            r["paired gain"] = r["study-average return"] - ref
    st.dataframe(pd.DataFrame(rows), hide_index=True, key="df.design.reps",
                 column_config={c: st.column_config.NumberColumn(format="%.1f") for c in rows[0]
                                if "return" in c or "TS" in c or "gain" in c}
                 | {"disengagement rate": st.column_config.NumberColumn(format="percent"),
                    "seconds": st.column_config.NumberColumn(format="%.1f")})


def _verdict_panel(run: runs.DesignRun) -> None:
    """Does this design beat TS(Update), by how much, and how sure is that (paired repetitions)."""
    if run.config.optimiser.method == runs.REFERENCE:
        st.info("This design runs TS(Update) itself, the reference the verdict compares with: choose another method to "
                "see whether it beats standard Thompson sampling.")
        return
    state.init_defaults({"design.margin": 0.0, "design.half_width": 0.0})
    with st.container(border=True):
        st.markdown("**Verdict: does this design beat standard Thompson sampling, TS(Update)?**")
        c1, c2, _ = st.columns([2, 2, 3])
        c1.number_input("Margin that matters (return units)", key="design.margin", min_value=0.0, max_value=1e6,
                        step=10.0, help="the gain over TS(Update) worth having: P(gain > margin) is reported; 0 = any "
                                        "gain")
        c2.number_input("Target ± width (0 = 2% of TS(Update))", key="design.half_width", min_value=0.0, max_value=1e6,
                        step=5.0, help="the 95% interval half-width a decision needs: the repetitions that reach it "
                                       "are estimated from the observed spread")
        width = float(st.session_state.get("design.half_width") or 0.0) or None
        v = run.verdict(float(st.session_state.get("design.margin") or 0.0), width)
        if v is None:
            st.caption("The verdict appears once the first repetition and its TS(Update) pair have finished.")
            return
        show = st.success if v.status == "better" else st.warning  # a worse design is a finding, not an error
        show(state.md(v.headline()))
        ci = v.interval
        panels.summary_metrics(st.columns(4), [
            ("Paired gain over TS(Update)", f"{v.gain:+,.1f}",
             "this design's study-average return minus TS(Update)'s at the same repetition (the same MRT cohort and "
             "random streams), averaged over repetitions" + (f"; 95% interval {ci[0]:+,.1f} to {ci[1]:+,.1f} "
                                                            "(Student's t)" if ci else "")),
            ("Repetitions won", f"{v.win_share:.0%} of {v.n}", "share of repetitions in which this design did better"),
            (f"P(gain > {v.margin:,.0f})", "n/a" if v.n < 2 else format_probability(v.p_above_margin),
             "probability that the mean gain exceeds the margin, under the flat-prior posterior of the mean (Student's "
             "t with n-1 degrees of freedom)"),
            (f"Repetitions for ± {v.width:,.1f}", "n/a" if v.reps_needed is None else f"{v.reps_needed:,}",
             "repetitions the 95% interval needs to be this narrow, from the spread observed so far")])
        warning = v.warning()
        if warning:
            st.warning(state.md(warning))
        st.caption(f"Paired by repetition: repetition r of this design and of TS(Update) meet the same MRT cohort "
                   f"(seed {run.config.seed}). The Repetitions tab shows how the estimate settled.")


def _protocol_downloads(run: runs.DesignRun) -> None:
    """The protocol-ready summary (Markdown, and HTML with the convergence chart) and the manifest of this run."""
    from bots_engine.export.protocol import design_summary, manifest, markdown_html
    from bots_engine.export.report import Section, html_report
    from bots_engine.study.summary import summarise

    margin = float(st.session_state.get("design.margin") or 0.0)
    width = float(st.session_state.get("design.half_width") or 0.0) or None
    key = ("protocol", margin, width)
    if key not in run.downloads:  # built once per verdict setting: the HTML embeds plotly.js (megabytes)
        summary = run.summary or summarise(run.config, [run.result], run.elapsed)
        v = run.verdict(margin, width)
        text = design_summary(run.config, summary, v)
        figures = [charts.gain_convergence({v.design: v.convergence()}, v.margin)] if v is not None and v.n > 1 else []
        page = html_report(f"Protocol summary: {run.config.name}", [
            Section("Summary", html=markdown_html(text.split("\n", 2)[2])),
            Section("Monte Carlo convergence", "The paired gain over TS(Update) after each repetition, with its 95% "
                    "interval." if figures else "One repetition: no convergence to show.", figures=figures),
            Section("The design", "The whole config: `bots run` takes it.", code=run.config.to_toml())])
        extra = {"verdict": None if v is None else v.to_dict(), "summary": summary.to_dict()}
        run.downloads[key] = (text.encode("utf-8"), page.encode("utf-8"), json.dumps(
            manifest(run.config, summary.reps, extra=extra), indent=1, default=str).encode("utf-8"))
    markdown, page_bytes, manifest_bytes = run.downloads[key]
    name = slug(run.config.name)
    st.markdown("**For the protocol**: a summary in words of the design, its schedule and calendar, the method and "
                "why, the operating characteristics with their intervals and the verdict; the manifest holds the "
                "config, seeds, versions and the command that reproduces it.")
    d1, d2, d3 = st.columns(3)
    d1.download_button("Protocol summary (Markdown)", markdown, file_name=f"{name}-protocol.md",
                       mime="text/markdown", key="dl.design.protocol_md")
    d2.download_button("Protocol summary (HTML)", page_bytes, file_name=f"{name}-protocol.html",
                       mime="text/html", key="dl.design.protocol_html")
    d3.download_button("Manifest (JSON)", manifest_bytes, file_name=f"{name}-manifest.json",
                       mime="application/json", key="dl.design.manifest")


if run is not None and not running:
    st.subheader("Results")
    label = run.label()
    with st.container(key=f"design-ended-{run.id}"):  # (the run's id as a class: a browser can tell whose end it is)
        if run.status == "finished":
            st.success(f"Simulated study {label}.")
        elif run.status == "stopped":
            st.warning(f"Simulated study {label}. The finished rounds are kept below; Run starts a new study.")
        elif run.status == "failed":
            st.error(f"The simulated study {label}. The rounds finished before are kept below.")
    if config is not None and run.config != config:
        st.info(f"These results are for the design as it was when Run was clicked ({run.config.optimiser.method}, "
                f"{run.config.schedule.label}); the form has changed since.")
    rounds = run.rounds
    if rounds:
        partial = run.partial_result()
        m = partial.metrics
        result = run.result
        many = run.reps > 1
        optimal = runs.optimal_for(run.config)
        s = run.summary
        over = f" (mean of {s.reps} repetitions)" if s is not None else (" (first repetition)" if many else "")
        cols = [*st.columns(3), *st.columns(3)]
        panels.summary_metrics(cols, [
            ("Study-average return" + over, s.study_average_return.format() if s else
             format_number(m["study_average_return"]),
             "mean return (total daily step count over the episode, in the model's units) over every participant of "
             "the study, MRT and Sobol included" + ("; ± one standard error over repetitions" if s else "")),
            ("Final-round mean return" + over, s.final_round_return.format() if s else format_number(m["final_round_return"]),
             f"mean return of the last round run (round {rounds[-1].round_index})"),
            ("Recommended-parameter return" + over, s.recommended_return.format() if s else
             (format_number(result.recommended_return) if result else "n/a"),
             "mean return of the final recommendation on fresh simulated participants (after the last round)"),
            ("Disengagement rate" + over, format_percent(s.disengagement_rate.mean if s else m["disengagement_rate"]),
             "share of participants who left the study"),
            ("Optimal ceiling", format_number(optimal),
             "exact optimum of these dynamics with C observed (n/a where not defined)"),
            ("Wall time", f"{run.elapsed:,.1f} s", "from Run to the end, the TS runs it is compared with included"),
        ])
        average = s.study_average_return.mean if s else m["study_average_return"]
        reading = units.real_reading(run.config.dynamics, average, run.config.schedule.episode_length)
        st.caption(f"Returns are in {units.unit_label(run.config.dynamics)}: what the dynamics count, not real steps "
                   + (f"- the study average reads {reading}." if reading else
                      "until you set a real unit and its scale on the Dynamics tab (real unit, real per model unit)."))
        _verdict_panel(run)
        if result is not None and result.recommendation is not None:
            panels.recommendation_caption(run.config, result.recommendation, run.interval)
        bound = panels.class_ceiling_line(run.config, "design", (s.study_average_return.mean if s else
                                                                 m["study_average_return"]) if result is not None else None)
        views = V.round_views(rounds)
        # only the open tab is drawn (each figure is built on the server and drawn by the browser - the GP tab
        # evaluates the posterior on a grid): a click on another tab draws that one
        tabs = st.tabs(RESULT_TABS, key=RESULT_TABS_KEY, on_change="rerun")
        draw = [lambda: panels.returns_chart(views, run.references | ({"class-ceiling bound (study average)": bound}
                                                                      if bound is not None else {}), optimal, "design",
                                             unit=units.unit_label(run.config.dynamics)),
                lambda: panels.gp_section(run.config, views, "design", run.final_gp),
                lambda: panels.trust_region_section(run.config, views, "design"),
                lambda: panels.proposals_chart(run.config, views, "design"),
                lambda: _participants_tab(run),
                lambda: panels.distributions_chart(views, "design"),
                lambda: _repetitions_tab(run)]  # one per label of RESULT_TABS, in order
        for tab, draw_tab in zip(tabs, draw, strict=True):
            if tab.open:
                with tab:
                    draw_tab()
        if result is not None:
            _protocol_downloads(run)
        if get_method(run.config.optimiser.method).family == "rl" and result is not None:
            st.caption("Deep-RL baselines: the 'recommended' return is the frozen final agent on fresh participants.")
    else:
        st.info("No round finished before the run ended.")


# ----------------------------------------------------------------------------- how big must the MRT be
MRT_SIZES_DEFAULT = "10,20,40,80"


def _mrt_sizes() -> tuple[list[int], str | None]:
    """The sizes typed in the panel, or why they cannot be used (the CLI's rule)."""
    from bots_engine.calibration.mrt_size import parse_sizes

    try:
        return parse_sizes(str(st.session_state.get("mrt.sizes", MRT_SIZES_DEFAULT))), None
    except ValueError as exc:
        return [], f"MRT sizes: {exc}"


def _mrt_start() -> None:
    sizes, problem = _mrt_sizes()
    if problem is None:
        state.start_job(state.MRT_SIZE_KEY, runs.MrtSizeJob(
            config=state.design_config(), sizes=tuple(sizes), reps=int(st.session_state.get("mrt.reps", 10)),
            returns=int(st.session_state.get("mrt.returns", 0)), seed=int(st.session_state.get("mrt.seed", 0))))


def _mrt_size_panel() -> None:
    """Per MRT size: the fit's precision, the power of the MRT's primary analysis, optionally the study's return."""
    from bots_engine.calibration.mrt_size import SizeRow, smallest_size

    st.subheader("How big must the MRT be?")
    st.caption("MRTs of each size are simulated in this design's world (its dynamics and episode length, its MRT "
               "action probabilities), each fitted as on the Calibrate page and analysed as an MRT usually is: the "
               "proximal effect of a message by weighted and centred least squares. Beside the simulated power, the "
               "closed-form MRT sample-size formula where its assumptions hold (no habituation, no disengagement).")
    state.init_defaults({"mrt.sizes": MRT_SIZES_DEFAULT, "mrt.reps": 10, "mrt.returns": 0, "mrt.seed": 0,
                         "mrt.target_power": 0.8, "mrt.target_identified": 0.9})
    c1, c2, c3, c4, c5, c6 = st.columns([2, 1, 1, 1, 1, 1])
    c1.text_input("MRT sizes", key="mrt.sizes", help="participant counts separated by commas, e.g. 10,20,40,80")
    c2.number_input("MRTs per size", key="mrt.reps", min_value=2, max_value=200, step=1)
    c3.number_input("Studies per size", key="mrt.returns", min_value=0, max_value=20, step=1,
                    help="also simulate the whole study with an MRT of each size, this many times (0: skip; slow)")
    c4.number_input("Seed", key="mrt.seed", min_value=0, max_value=2**31 - 1, step=1)
    c5.number_input("Target power", key="mrt.target_power", min_value=0.05, max_value=1.0, step=0.05)
    c6.number_input("Target identified", key="mrt.target_identified", min_value=0.05, max_value=1.0, step=0.05,
                    help="the least share of MRTs in which every parameter is identified")
    sizes, problem = _mrt_sizes()
    if problem:
        st.error(state.md(problem))
    job = state.job_of(state.MRT_SIZE_KEY, "mrt-size")
    busy = job is not None and job.running
    b1, b2, _ = st.columns([1, 1, 4])
    b1.button("Compute sizes", key="btn.mrt_size", on_click=_mrt_start, disabled=busy or bool(problem))
    b2.button("Stop", key="btn.mrt_stop", on_click=state.stop_job, args=(state.MRT_SIZE_KEY, "mrt-size"),
              disabled=not busy or not state.may_stop(job))
    if busy:
        panels.job_progress(state.MRT_SIZE_KEY, "mrt-size", lambda j: j.detail or "starting")
        return
    if job is None:
        return
    if job.status == "failed":
        st.error(f"The MRT-size calculation failed: {state.md(job.message)}")
        return
    if job.status == "stopped" or job.result is None:
        st.warning("The MRT-size calculation was stopped before it finished.")
        return
    res = job.result
    rows = res["sizes"]
    tp, ti = float(st.session_state["mrt.target_power"]), float(st.session_state["mrt.target_identified"])
    best = smallest_size([SizeRow.from_dict(r) for r in rows], tp, ti)
    effect = (f"Proximal effect of a message {res['effect']:.3g} steps (residual sd {res['residual_sd']:.3g}, "
              f"standardised {res['standardised_effect']:.3g}), {res['reps']} MRTs per size.")
    formula = ("" if res["formula_applies"] else " The closed-form formula does not apply here: "
               + "; ".join(res["formula_not_applicable_because"]) + ".")
    (st.success if best is not None else st.warning)(
        (f"The smallest size meeting power {tp:.0%} and every parameter identified in {ti:.0%} of MRTs: {best} "
         "participants." if best is not None else
         f"None of these sizes meets power {tp:.0%} and every parameter identified in {ti:.0%} of MRTs.")
        + " " + effect + formula)
    st.plotly_chart(charts.mrt_size_curves(rows, tp, ti), key="chart.design.mrt_size")
    table = pd.DataFrame([{
        "participants": r["participants"], "power (simulated)": r["power"], "± MC se": r["power_se"],
        "power (formula)": r["formula_power"],
        "least share identified": min(r["identified_share"].values()) if r["identified_share"] else None,
        "least identified parameter": min(r["identified_share"], key=r["identified_share"].get)
        if r["identified_share"] else None,
        "tailored gain: median 95% width": r["median_interval_width"].get("tailored_reward"),
        "habituation increment: median 95% width": r["median_interval_width"].get("habituation_increment"),
        "seconds per fit": r["seconds_per_fit"]} for r in rows])
    st.dataframe(table, hide_index=True, key="df.design.mrt_size")
    if res.get("returns"):
        st.plotly_chart(charts.axis_curves([{"series": "this design", "x": r["participants"],
                                             "mean": r["study_average_return"], "se": r["se"] or 0.0}
                                            for r in res["returns"]], "MRT participants",
                                           "Study-average return by MRT size"), key="chart.design.mrt_returns")
    st.download_button("MRT sizes (JSON)", json.dumps(res, indent=1, default=str), file_name="mrt-size.json",
                       key="dl.design.mrt_size")


with st.expander("How big must the MRT be?", expanded=state.job_of(state.MRT_SIZE_KEY, "mrt-size") is not None):
    _mrt_size_panel()
