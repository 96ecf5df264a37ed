"""Study plan: the calendar of the current design, its duration, and every download."""

from __future__ import annotations

import pandas as pd
import streamlit as st

from app import state
from bots_engine.common import slug as file_stem
from bots_engine.export import charts
from bots_engine.export.tables import (
    decisions_table,
    participants_table,
    rounds_table,
    schedule_warnings,
    study_plan,
)
from bots_engine.study.core import Study

st.title("Study plan")
config = state.design_config()
errors = state.design_errors()
st.caption(f"The calendar of the current design ({state.md(config.name)}: {config.optimiser.method}, {config.schedule.label}). "
           "Change the design on the Design & simulate page.")
if errors:
    st.warning("The design form has problems, so this page shows the last valid design. Fix them on Design & "
               "simulate: " + "; ".join(errors))

s = config.schedule
phase_of = Study(config).phase_of
rows = []
for i, size in enumerate(s.round_sizes):
    start, end = s.round_dates(i)
    rows.append({"round": i, "phase": phase_of(i), "participants": size, "start": start, "end": end})
days = s.duration_days
end_date = rows[-1]["end"]

c = st.columns(4)
c[0].metric("Rounds", f"{s.num_rounds}")
c[1].metric("Participants", f"{s.total_participants}")
c[2].metric("Total duration", f"{days:,} days", help="rounds x episode length + the gaps between rounds")
c[3].metric("Last day", end_date.isoformat())
for warning in schedule_warnings(config):
    st.warning(warning + ".")

st.plotly_chart(charts.plan_timeline(rows), key="chart.plan.timeline")
calendar = pd.DataFrame([{**r, "phase": charts.PHASE_LABELS.get(r["phase"], r["phase"]),
                          "start": r["start"].isoformat(), "end": r["end"].isoformat()} for r in rows])
st.dataframe(calendar, hide_index=True, key="df.plan.calendar")

# ----------------------------------------------------------------------------- downloads
st.subheader("Downloads")
run = state.current_run()
run_matches = run is not None and run.config == config and bool(run.rounds)
with_simulated = run_matches and st.checkbox(
    "Fill in the simulated run's parameter values", value=False, key="chk.plan.simulated",
    help="off: the plan leaves the parameters of the rounds after the MRT empty - they are decided when each round "
         "comes, from the data so far. On: the values of this design's simulated run, labelled as simulated in the "
         "plan's 'parameters' column (an illustration, not protocol values)")
plan_df = study_plan(config, [r.proposal for r in run.rounds] if with_simulated else None)
slug = file_stem(config.name, "study")

d1, d2 = st.columns(2)
with d1:
    st.download_button("Study plan (CSV)", plan_df.to_csv(index=False, float_format="%.6g").encode("utf-8"),
                       file_name=f"{slug}-plan.csv",
                       mime="text/csv", key="dl.plan.plan",
                       help="one row per participant slot: round, phase, cohort dates"
                            + (" and the simulated run's parameter values, labelled as simulated" if with_simulated
                               else ""))
    st.caption(f"{len(plan_df)} participant slots" + (
        ", with the parameter values of the simulated run (labelled as simulated: not protocol values)"
        if with_simulated else "; the rounds after the MRT get their parameters when they come"))
with d2:
    st.download_button("Config (TOML for `bots run`)", config.to_toml().encode("utf-8"), file_name=f"{slug}.toml",
                       mime="application/toml", key="dl.plan.config",
                       help="the whole design; `bots run FILE` simulates it, `bots study new` starts a real study")

if run is None or not run.rounds:
    st.info("Simulate the design on Design & simulate to download its results (rounds, participants, decisions).")
else:
    results = run.results()
    if not run_matches:
        st.caption(f"The results below are of the last simulated run ({state.md(run.config.name)}: "
                   f"{run.config.optimiser.method}, "
                   f"{run.config.schedule.label}), which differs from the current design.")
    st.markdown(f"**Results of the simulated run** ({run.label()}; {len(results)} repetition"
                f"{'s' if len(results) > 1 else ''})")
    progress = (run.rounds_done, len(run.rep_results), run.status)

    def csv(name: str, table) -> bytes:
        """The table's CSV, made once per state of the run (not on every rerun of this page)."""
        key = (name, progress)
        if key not in run.downloads:
            for stale in [k for k in run.downloads if k[1] != progress]:
                del run.downloads[stale]
            fmt = "%.6g" if name == "decisions" else None
            run.downloads[key] = table(results).to_csv(index=False, float_format=fmt).encode("utf-8")
        return run.downloads[key]

    r1, r2, r3 = st.columns(3)
    with r1:
        st.download_button("Rounds (CSV)", csv("rounds", rounds_table),
                           file_name=f"{slug}-rounds.csv", mime="text/csv", key="dl.plan.rounds",
                           help="one row per round and repetition")
    with r2:
        st.download_button("Participants (CSV)", csv("participants", participants_table),
                           file_name=f"{slug}-participants.csv", mime="text/csv", key="dl.plan.participants",
                           help="one row per participant: return, days in study, parameters, action counts")
    with r3:
        st.download_button("Decisions (CSV)", csv("decisions", decisions_table),
                           file_name=f"{slug}-decisions.csv", mime="text/csv", key="dl.plan.decisions",
                           help="one row per participant-day: features, action, its probability, reward")
