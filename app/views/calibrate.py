"""Calibrate to data: fit the JITAI dynamics to a pilot's decision log or a study's recorded rounds.

The fit runs as a background job in the server's worker processes (:class:`app.runs.CalibrateJob`)
with progress and Stop; the page shows the estimates with their intervals, what the data cannot pin
down, the checks and the verdict, and offers the fitted world to the Design & simulate page, its
draws to the Scenarios page (written into the server's sweeps folder, ``fitted/``), and
``fitted.toml``, the draws, ``fit.json`` and the report as downloads. Study files are read only
from the server's studies folder.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import pandas as pd
import streamlit as st

from app import form, runs, state
from bots_engine.calibration.checks import FAMILIES, REPLICATES
from bots_engine.calibration.model import BY_NAME, PARAMETERS
from bots_engine.common import write_atomic
from bots_engine.config import ConfigError, StudyConfig
from bots_engine.export import charts
from bots_engine.export.calibration import X_AXES, check_x
from bots_engine.storage.store import StoreError, StudyStore

UPLOAD, STUDY = "Upload a decision log (CSV)", "A study's recorded rounds"
FITTED_FOLDER = "fitted"  # inside the sweeps folder: fitted worlds and their draws, offered on the Scenarios page
MSG_KEY = "_cal_message"

st.title("Calibrate the simulator to your data")
st.caption("Fit the JITAI dynamics to a pilot or to the MRT of your own study: how participants respond to messages, "
           "habituate and disengage. Habituation and disengagement are reconstructed from the logged actions, never "
           "read from the log. The result is a world you can plan on - and the worlds its uncertainty allows.")

state.init_defaults({"cal.source": UPLOAD, "cal.fixed": [], "cal.draws": 20, "cal.seed": 0})


def _studies() -> tuple[Path, list[str]]:
    folder = Path(state.studies_folder_default()).resolve()
    files = sorted(p.name for p in folder.glob("*.db") if p.is_file() and not p.is_symlink()) if folder.is_dir() else []
    return folder, files


def _study_config(name: str | None) -> StudyConfig | None:
    """The config of study file ``name`` of the studies folder (None: not one of its files, or unreadable)."""
    folder, files = _studies()
    if name not in files:
        return None
    try:
        with StudyStore.open(folder / name, readonly=True) as store:
            return store.study().config
    except (StoreError, ConfigError):
        return None


def _family() -> StudyConfig:
    """The config whose model family, episode length and values the fit uses: the study's own, else the design's."""
    if st.session_state.get("cal.source") == STUDY:
        own = _study_config(st.session_state.get("cal.study"))
        if own is not None:
            return own
    return state.design_config()


def _start() -> None:
    config = _family()
    fixed = {n: BY_NAME[n].value(config.dynamics) for n in st.session_state.get("cal.fixed", [])}
    job = runs.CalibrateJob(config=config, fixed=fixed, draws=int(st.session_state.get("cal.draws", 20)),
                            seed=int(st.session_state.get("cal.seed", 0)))
    if st.session_state.get("cal.source") == STUDY:
        folder, files = _studies()
        name = st.session_state.get("cal.study")
        if name not in files:  # the server's listing is the only way to name a file
            st.session_state[MSG_KEY] = ("error", "Choose a study file of the studies folder first.")
            return
        job.db, job.file_name = str(folder / name), name
    else:
        up = st.session_state.get("upload.cal_log")
        if up is None:
            st.session_state[MSG_KEY] = ("error", "Choose a decision log (CSV) to fit first.")
            return
        job.data, job.file_name = up.getvalue(), up.name
    state.start_job(state.CALIBRATE_KEY, job)


def _stop() -> None:
    state.stop_job(state.CALIBRATE_KEY, "calibrate")


def _open_on_design(result: dict) -> None:
    config = state.design_config().with_overrides(dynamics=result["dynamics"]).with_overrides(
        name=f"{state.design_config().name} ({result['name']})")
    form.load_config_into_form(config)
    state.set_design(*form.build_config())
    st.session_state["_cal_switch"] = True


def _send_to_scenarios(result: dict) -> None:
    folder = Path(state.sweeps_folder_default()).expanduser().resolve() / FITTED_FOLDER / result["name"]
    folder.mkdir(parents=True, exist_ok=True)
    write_atomic(folder / "fitted.toml", lambda f: f.write(result["fitted_toml"]))
    for old in folder.glob("draw-*.toml"):
        old.unlink()
    for i, text in enumerate(result["draws_toml"], start=1):
        write_atomic(folder / f"draw-{i:02d}.toml", lambda f, t=text: f.write(t))
    paths = [str(folder / "fitted.toml")] + [str(folder / f"draw-{i:02d}.toml")
                                              for i in range(1, len(result["draws_toml"]) + 1)]
    st.session_state["sweep.scenarios"] = paths
    st.session_state[MSG_KEY] = ("ok", f"The fitted world and its {len(result['draws_toml'])} draws are on the Scenarios "
                                       "page (chosen as its scenarios).")


def _draws_zip(result: dict) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("fitted.toml", result["fitted_toml"])
        for i, text in enumerate(result["draws_toml"], start=1):
            z.writestr(f"draws/draw-{i:02d}.toml", text)
    return buf.getvalue()


# ----------------------------------------------------------------------------- the form
if st.session_state.pop("_cal_switch", False):
    st.switch_page("views/design.py")
msg = st.session_state.pop(MSG_KEY, None)
if msg:
    (st.success if msg[0] == "ok" else st.error)(state.md(msg[1]))

design = state.design_config()
c1, c2 = st.columns([3, 2])
with c1:
    st.radio("Data", [UPLOAD, STUDY], key="cal.source", horizontal=True)
    if st.session_state.get("cal.source") == STUDY:
        folder, files = _studies()
        if files:
            state.valid_choice("cal.study", files, files[0])
            st.selectbox("Study file", files, key="cal.study", help=f"the *.db files in {folder}; their recorded "
                         "rounds are fitted with the study's own config")
        else:
            st.info(f"No study file in {state.md(folder)} yet (the Run a study page creates them).")
    else:
        st.file_uploader("Decision log (CSV)", type=["csv"], key="upload.cal_log",
                         help="columns participant, day, C (the true context), action, reward, and optionally "
                              "probability and disengaged; others (H and D among them) are ignored")
    family = _family()
    whose = "the study's own config" if family is not design else "the current design (Design & simulate)"
    st.caption(f"Model family and episode length from {whose}: {family.dynamics.variant} variant"
               + (f" ({family.dynamics.stochastic_kind} noise)" if family.dynamics.variant == "stochastic" else "")
               + f", {family.schedule.episode_length} days. Parameters the data cannot pin down, and those held "
               "fixed, take its values.")
with c2:
    st.multiselect("Hold fixed (at the config's value)", [p.name for p in PARAMETERS], key="cal.fixed",
                   format_func=lambda n: BY_NAME[n].label)
    a, b = st.columns(2)
    a.number_input("Draws", key="cal.draws", min_value=0, max_value=200, step=1,
                   help="scenario files drawn from the fit's uncertainty, for a robustness sweep")
    b.number_input("Seed", key="cal.seed", min_value=0, step=1)

job = state.job_of(state.CALIBRATE_KEY, "calibrate")
running = job is not None and job.running
b1, b2, _ = st.columns([1, 1, 4])
b1.button("Fit", key="btn.cal_fit", type="primary", on_click=_start, disabled=running)
b2.button("Stop", key="btn.cal_stop", on_click=_stop, disabled=not running or not state.may_stop(job),
          help="stop after the step in progress")
if job is not None and not state.may_stop(job):
    st.caption(state.READ_ONLY_NOTE)

if running:
    from app import panels

    panels.job_progress(state.CALIBRATE_KEY, "calibrate", lambda j: f"step {j.done + 1} of {j.total}: {j.detail}")
elif job is not None and job.status == "failed":
    st.error(f"The fit failed: {state.md(job.message)}")
elif job is not None and job.status == "stopped":
    st.warning("The fit was stopped before it finished.")

result = job.result if job is not None and not running else None
if result:
    st.subheader(f"Verdict: the model {'fits' if result['verdict'] == 'fits' else 'does NOT fit'} the data")
    data = result["document"]["data"]
    st.caption(f"{state.md(job.file_name)}: {data['participants']} participants, {data['logged_days']} logged days.")
    for w in result["warnings"]:
        st.warning(state.md(w))
    table = pd.DataFrame(result["table"])
    st.dataframe(table, hide_index=True, key="df.cal.estimates", height=38 + 35 * len(table),  # every row shows
                 column_config={**{c: st.column_config.NumberColumn(format="%.4g")
                                   for c in ("config value", "estimate", "fitted world")},
                                "note": st.column_config.TextColumn(width="large")})
    loose = [r["parameter"] for r in result["table"] if r["identified"] == "no"]
    if loose:
        st.info("Not identified by these data (the fitted world keeps the config's values, except the leaving "
                "parameters, which it takes together at the fit's point; the draws of the leaving parameters span what "
                f"the data allow): {state.md(', '.join(loose))}.")
    for note in result["notes"]:
        st.caption(state.md(note))
    d1, d2, d3, d4 = st.columns(4)
    d1.button("Open on Design & simulate", key="btn.cal_design", on_click=_open_on_design, args=(result,),
              help="the current design with the fitted world as its dynamics")
    d2.button("Send the draws to Scenarios", key="btn.cal_scenarios", on_click=_send_to_scenarios, args=(result,),
              disabled=not result["draws_toml"])
    d3.download_button("fitted.toml", result["fitted_toml"], file_name="fitted.toml", key="dl.cal_fitted")
    d4.download_button("fitted.toml + draws (zip)", _draws_zip(result), file_name=f"{result['name']}-draws.zip",
                       key="dl.cal_draws")
    e1, e2, _ = st.columns([1, 1, 2])
    e1.download_button("report.html", result["report_html"], file_name="report.html", mime="text/html",
                       key="dl.cal_report")
    e2.download_button("fit.json", json.dumps(result["document"], indent=1, default=str), file_name="fit.json",
                       key="dl.cal_json")
    st.subheader("Checks: the log against replays of its design in the fitted world")
    st.caption(f"Each chart sets a summary of the log beside {REPLICATES} replays of the logged design in worlds drawn "
               f"from the fit; a p-value below 0.05/{len(FAMILIES)} is a misfit (the model family cannot produce data "
               "like these).")
    cols = st.columns(2)
    for i, (name, c) in enumerate(result["checks"].items()):
        fig = charts.fit_check(c["label"], check_x(name, len(c["observed"])), c["observed"], c["expected"], c["lo95"],
                               c["hi95"], *X_AXES[name], c["p_value"], c["misfit"])
        cols[i % 2].plotly_chart(fig, key=f"chart.cal.{name}")
elif job is None:
    st.info("Choose the data and click Fit. An MRT randomises messages, so its log is exactly what identifies how "
            "participants respond to them; any later round's log fits too.")
