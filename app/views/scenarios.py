"""Scenarios: which design holds up across the dynamics we cannot know - a design × scenario × method sweep on Dask.

The sweep runs as a background job (:class:`app.runs.SweepJob`) on a Dask cluster - a local one by
default, or any scheduler typed in - and writes its results into a sweep folder as each task
finishes, exactly as ``bots sweep`` does; the page shows the table and the heatmap as they grow.
A folder written by ``bots sweep`` opens here too. One Dask client serves the whole app process.
"""

from __future__ import annotations

import os
from pathlib import Path

import streamlit as st
import tomli_w

from app import jobs, runs, state
from bots_engine.config import ConfigError
from bots_engine.methods import METHOD_NAMES, get_method
from bots_engine.sweeps.analysis import summary_table
from bots_engine.sweeps.report import build_report, heatmap_figures, load_sweep, report_table
from bots_engine.sweeps.runner import local_cluster
from bots_engine.sweeps.scenarios import list_scenarios, load_scenario, presets_dir
from bots_engine.sweeps.spec import sweep_from_dict
from bots_engine.sweeps.store import DB_NAME

LOCAL, REMOTE = "This machine (a local Dask cluster)", "A Dask scheduler"
CURRENT = "current design (Design & simulate page)"

st.title("Scenarios: which design holds up?")
st.caption("Designs × dynamics scenarios × methods, each repeated: the operating characteristics of a design under the "
           "dynamics you consider plausible, with Monte Carlo uncertainty, and its gain over standard TS. Runs on Dask - "
           "this machine by default, or a cluster - and resumes where it stopped. Returns are a participant's total "
           "daily step count over the episode.")


class DaskPool:
    """The app's Dask client (held in an object: Streamlit's cache refuses awaitables like a bare Client)."""

    def __init__(self, client, cluster=None):
        self.client, self.cluster = client, cluster


@st.cache_resource(show_spinner="Starting the Dask cluster ...")
def dask_pool(address: str | None, workers: int) -> DaskPool:
    """One Dask client per app process and address (a second Client would start a second cluster)."""
    from dask.distributed import Client

    if address:
        try:
            return DaskPool(Client(address, timeout="10s"))
        except (OSError, TimeoutError) as exc:
            raise ConfigError([f"Scheduler address {address}: no Dask scheduler answered within 10 s ({exc})"]) from None
    cluster = local_cluster(workers)
    return DaskPool(Client(cluster), cluster)


names = state.preset_names()
state.init_defaults({"sweep.designs": [n for n in names if n in ("figure1-r4b60.toml", "figure1-r14b10.toml")]
                     or names[:1], "sweep.scenarios": ["default", "fast-habituation", "noisy-context"],
                     "sweep.methods": ["bots-budget", "turbo-qei"], "sweep.spaces": ["beta"], "sweep.reps": 3, "sweep.seed": 0,
                     "sweep.reference": "ts-update", "sweep.where": LOCAL, "sweep.address": "",
                     "sweep.workers": max(1, os.cpu_count() or 1), "sweep.name": "my-sweep",
                     "sweep.folder": state.sweeps_folder_default(), "sweep.open": ""})
scenario_names = list_scenarios()

c1, c2 = st.columns(2)
with c1:
    st.multiselect("Designs", [CURRENT, *names], key="sweep.designs",
                   help="presets from presets/ and the design of the Design & simulate page; each runs in every scenario")
    st.multiselect("Scenarios", scenario_names, key="sweep.scenarios",
                   help="dynamics overlays from presets/scenarios/: each is one plausible truth")
    st.multiselect("Methods", list(METHOD_NAMES), key="sweep.methods", format_func=lambda m: get_method(m).display)
with c2:
    st.multiselect("Parameter spaces", ["beta", "beta+sigma", "beta+sigma_a"], key="sweep.spaces",
                   help="for the BO methods; TS and deep RL search no space")
    a, b = st.columns(2)
    a.number_input("Repetitions", key="sweep.reps", step=1, min_value=1, max_value=1000)
    b.number_input("Seed", key="sweep.seed", step=1, min_value=0)
    st.selectbox("Reference for paired gains", list(METHOD_NAMES), key="sweep.reference",
                 format_func=lambda m: get_method(m).display, help="every method is compared with it, repetition by "
                                                                   "repetition (it is run too)")
with st.expander("What the chosen scenarios assume", expanded=False):
    for name in st.session_state.get("sweep.scenarios", []):
        try:
            st.markdown(f"**{name}**: {load_scenario(name).description}")
        except ConfigError as exc:
            st.error("; ".join(exc.problems))

w1, w2, w3 = st.columns([2, 2, 2])
with w1:
    st.radio("Where to run", [LOCAL, REMOTE], key="sweep.where")
with w2:
    if st.session_state.get("sweep.where") == REMOTE:
        st.text_input("Scheduler address", key="sweep.address", placeholder="tcp://host:8786",
                      help="a running `dask scheduler` whose workers have this bots-engine installed")
    else:
        st.number_input("Local workers", key="sweep.workers", step=1, min_value=1, max_value=max(1, os.cpu_count() or 1),
                        help="worker processes, one thread each (the cluster starts once per app process)")
with w3:
    st.text_input("Sweep name", key="sweep.name", help="the results go into a folder of this name")
    st.text_input("Sweeps folder", key="sweep.folder", help=f"where sweep folders are kept (${state.SWEEPS_ENV})")


def _sweep():
    """The sweep the form describes, expanded (``ConfigError`` naming every problem)."""
    data = {"name": st.session_state.get("sweep.name") or "sweep", "seed": int(st.session_state.get("sweep.seed", 0)),
            "repetitions": int(st.session_state.get("sweep.reps", 1)),
            "reference": st.session_state.get("sweep.reference"), "methods": list(st.session_state.get("sweep.methods", [])),
            "spaces": list(st.session_state.get("sweep.spaces", [])) or ["beta"],
            "scenarios": list(st.session_state.get("sweep.scenarios", [])),
            "designs": [{"name": "current design", "config": state.design_config().to_dict()} if n == CURRENT else
                        {"name": n.removesuffix(".toml"), "preset": n} for n in st.session_state.get("sweep.designs", [])]}
    text = "# made on the Scenarios page; `bots sweep THIS.toml --out DIR` runs it from the command line\n"
    return sweep_from_dict(data, presets_dir(), "the sweep", text + tomli_w.dumps(data))


def _folder() -> Path:
    name = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in str(st.session_state.get("sweep.name") or ""))
    return Path(str(st.session_state.get("sweep.folder") or "sweeps")).expanduser() / (name.strip("._") or "sweep")


def _start() -> None:
    try:
        sweep = _sweep()
        remote = st.session_state.get("sweep.where") == REMOTE
        address = str(st.session_state.get("sweep.address") or "").strip() if remote else None
        if remote and not address:
            raise ConfigError(["Scheduler address: type the address of a running Dask scheduler (tcp://host:8786)"])
        client = dask_pool(address, int(st.session_state.get("sweep.workers", 1))).client
    except ConfigError as exc:
        st.session_state["_sweep_problem"] = "; ".join(exc.problems)
        return
    st.session_state.pop("_sweep_problem", None)
    job = runs.SweepJob(sweep=sweep, folder=str(_folder()), client=client, where=address or "the local cluster")
    state.follow(state.SWEEP_KEY, jobs.register(job))
    st.session_state["sweep.open"] = str(_folder())


def _stop() -> None:
    job = state.job_of(state.SWEEP_KEY, "sweep")
    if job is not None:
        job.request_stop()


problems = []
try:
    planned = _sweep()
except ConfigError as exc:
    planned, problems = None, exc.problems
job = state.job_of(state.SWEEP_KEY, "sweep")
running = job is not None and job.running
r1, r2, r3 = st.columns([2, 1, 5])
r1.button("Run the sweep", key="btn.sweep_run", type="primary", on_click=_start, disabled=bool(problems) or running)
r2.button("Stop", key="btn.sweep_stop", on_click=_stop, disabled=not running,
          help="stop after the tasks in flight; what has finished is kept, and Run resumes")
if planned is not None:
    distinct = len({t.key for t in planned.tasks})
    seconds = sum(runs.estimate_seconds(t.config, 1) for t in {t.key: t for t in planned.tasks}.values())
    workers = max(1, int(st.session_state.get("sweep.workers", 1)))
    r3.caption(f"{len(planned.tasks)} tasks ({distinct} distinct) into {_folder()}: about "
               f"{jobs.format_duration(seconds / workers)} on {workers} local worker(s); finished tasks in the folder "
               "are not run again.")
for p in problems:
    st.error(p)
if st.session_state.get("_sweep_problem"):
    st.error(st.session_state["_sweep_problem"])

st.text_input("Open a sweep folder", key="sweep.open",
              help="a folder written by this page or by `bots sweep SWEEP.toml --out DIR`")


def _results(folder: Path) -> None:
    """The summary, the heatmaps, the per-scenario charts and the downloads of the sweep in ``folder``."""
    try:
        sweep, rows = load_sweep(folder)
    except (FileNotFoundError, ConfigError) as exc:
        st.info(str(exc) if isinstance(exc, FileNotFoundError) else "; ".join(exc.problems))
        return
    summary = summary_table(sweep, rows)
    done = sum(r["status"] == "done" for r in rows.values())
    st.markdown(f"**{sweep.spec.name}** ({folder}): {done} of {len({t.key for t in sweep.tasks})} distinct tasks done.")
    st.dataframe(report_table(summary), hide_index=True, key="df.sweep.summary")
    figs = heatmap_figures(summary, sweep.spec)
    for k, fig in enumerate(figs):
        st.plotly_chart(fig, key=f"chart.sweep.heat.{k}")
    if figs:
        st.caption("★ marks the best design in each scenario; '◆ robust' marks the design whose worst scenario is "
                   "best (max-min).")
    d1, d2, _ = st.columns([1, 1, 3])
    d1.download_button("Summary (CSV)", summary.to_csv(index=False).encode("utf-8"), file_name=f"{sweep.spec.name}.csv",
                       mime="text/csv", key="dl.sweep.csv")
    if d2.button("Make the report", key="btn.sweep_report", help="one HTML file that opens offline"):
        st.session_state["_sweep_report"] = (str(folder), done, build_report(folder).encode("utf-8"))
    prepared = st.session_state.get("_sweep_report")
    if prepared and prepared[0] == str(folder) and prepared[1] == done:
        d2.download_button("Download the report", prepared[2], file_name=f"{sweep.spec.name}-report.html",
                           mime="text/html", key="dl.sweep.html")


if running:
    @st.fragment(run_every=2.0)
    def _live() -> None:
        job = state.job_of(state.SWEEP_KEY, "sweep")
        if job is None or not job.running:
            st.rerun()
        eta = job.eta_seconds()
        st.progress(job.fraction, text=f"{job.done} of {job.total} distinct tasks - {job.detail}"
                    + (f" - about {jobs.format_duration(eta)} left" if eta else ""))
        if job.dashboard:
            st.caption(f"Dask dashboard: {job.dashboard}")
        if (Path(job.folder) / DB_NAME).is_file():
            _results(Path(job.folder))

    _live()
else:
    if job is not None and job.status == "failed":
        st.error(f"The sweep failed: {job.message}")
    elif job is not None and job.status == "stopped":
        st.warning("The sweep was stopped; what finished is kept, and Run resumes it.")
    target = str(st.session_state.get("sweep.open") or "").strip()
    if target:
        _results(Path(target).expanduser())
    st.caption("From the command line: `bots sweep SWEEP.toml --out DIR` runs the same kind of sweep (examples in "
               "presets/sweeps/), `bots report DIR --out report.html` writes its report, and the folder opens here.")
