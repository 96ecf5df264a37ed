"""Scenarios: which design holds up across the dynamics we cannot know - a design × scenario × method sweep on Dask.

The sweep runs as a background job (:class:`app.runs.SweepJob`) on a Dask cluster - the server's
own worker processes (:mod:`app.workers`) by default, or a scheduler the server's operator
configured by name (``$BOTS_DASK_SCHEDULERS``; never an address typed into the page: a scheduler
can run code in whatever connects to it) - and writes its results into a folder of the sweeps
folder (``$BOTS_SWEEPS_DIR``, else ./sweeps) as each task finishes, exactly as ``bots sweep`` does;
the page shows the table and the heatmap as they grow. Folders ``bots sweep`` wrote into the sweeps
folder open here too; nothing outside it is read or written.
"""

from __future__ import annotations

from pathlib import Path

import streamlit as st
import tomli_w

from app import jobs, runs, state, workers
from bots_engine.config import ConfigError
from bots_engine.methods import METHOD_NAMES, get_method
from bots_engine.sweeps.analysis import design_picks, summary_table
from bots_engine.sweeps.report import (
    PICKS_NOTE,
    build_report,
    heatmap_figures,
    load_sweep,
    mc_warnings,
    picks_table,
    protocol_summary,
    report_table,
    verdict_table,
)
from bots_engine.sweeps.scenarios import list_scenarios, load_scenario, presets_dir
from bots_engine.sweeps.spec import sweep_from_dict
from bots_engine.sweeps.store import DB_NAME

LOCAL = "This server's worker processes"
PAGE_MAX_TASKS = 5_000  # the largest sweep the page expands (bots sweep takes up to 20,000, or --max-tasks N)
CURRENT = "current design (Design & simulate page)"

st.title("Scenarios: which design holds up?")
st.caption("Designs × dynamics scenarios × methods, each repeated: the operating characteristics of a design under the "
           "dynamics you consider plausible, with Monte Carlo uncertainty, and its gain over standard TS. Runs on Dask - "
           "this machine by default, or a cluster - and resumes where it stopped. Returns are a participant's total "
           "daily step count over the episode, in the model's units.")


@st.cache_resource(show_spinner="Connecting to the Dask scheduler ...")
def _remote_pool(name: str, address: str) -> workers.DaskPool:
    """One client per configured scheduler and server process (``connect`` checks the address and uses TLS)."""
    return workers.remote_pool(address)


def _schedulers() -> tuple[dict[str, str], str | None]:
    """The schedulers the server's operator configured, by name (and why none could be read)."""
    from bots_engine.sweeps.schedulers import configured_schedulers

    try:
        return configured_schedulers(), None
    except ConfigError as exc:
        return {}, "; ".join(exc.problems)


def _where_label(choice: str) -> str:
    return choice if choice == LOCAL else f"Configured scheduler: {choice}"


def _local_workers() -> int:
    try:
        return workers.worker_count()
    except workers.WorkerError:
        return 1


def _root() -> Path:
    """The sweeps folder: every sweep folder of this page lives directly inside it."""
    return Path(state.sweeps_folder_default()).expanduser()


def _sweep_folders() -> list[str]:
    """The sweep folders in the sweeps folder (those holding a results file), newest first."""
    root = _root()
    if not root.is_dir():
        return []
    found = [p for p in root.iterdir() if p.is_dir() and not p.is_symlink() and (p / DB_NAME).is_file()]
    return [p.name for p in sorted(found, key=lambda p: p.stat().st_mtime, reverse=True)]


names = state.preset_names()
FOLDER_PARAM = "sweepdir"  # the URL names the open sweep folder too: a reload or a link reopens its results


def _restore_followed() -> None:
    """A reload or a ``?sweep=`` link in a new browser: fill the form from the followed sweep, once per job."""
    job = state.job_of(state.SWEEP_KEY, "sweep")
    if job is None or st.session_state.get("_sweep_restored") == job.id:
        return
    st.session_state["_sweep_restored"] = job.id
    spec = job.sweep.spec
    st.session_state["sweep.designs"] = [CURRENT if d.config is not None else d.preset for d in spec.designs
                                         if d.config is not None or d.preset in names]
    st.session_state["sweep.scenarios"] = list(spec.scenarios)
    st.session_state["sweep.methods"] = list(spec.methods)
    st.session_state["sweep.spaces"] = list(spec.spaces)
    st.session_state["sweep.reps"], st.session_state["sweep.seed"] = int(spec.repetitions), int(spec.seed)
    st.session_state["sweep.reference"] = spec.reference or "ts-update"
    st.session_state["sweep.margin"] = float(spec.margin)
    st.session_state["sweep.half_width"] = float(spec.half_width or 0.0)
    st.session_state["sweep.name"] = spec.name
    st.session_state["sweep.open"] = Path(job.folder).name


_restore_followed()
if "sweep.open" not in st.session_state and st.query_params.get(FOLDER_PARAM):
    st.session_state["sweep.open"] = st.query_params.get(FOLDER_PARAM)
state.init_defaults({"sweep.designs": [n for n in names if n in ("figure1-r4b60.toml", "figure1-r14b10.toml")]
                     or names[:1], "sweep.scenarios": ["default", "fast-habituation", "noisy-context"],
                     "sweep.methods": ["bots-budget", "turbo-qei"], "sweep.spaces": ["beta"], "sweep.reps": 3, "sweep.seed": 0,
                     "sweep.reference": "ts-update", "sweep.margin": 0.0, "sweep.half_width": 0.0,
                     "sweep.where": LOCAL, "sweep.name": "my-sweep", "sweep.open": ""})
FITTED = "fitted"  # the Calibrate page's fitted worlds and their draws, in the sweeps folder


def _fitted_scenarios() -> list[str]:
    """Scenario files the Calibrate page wrote (``<sweeps folder>/fitted/<name>/*.toml``), as paths."""
    folder = (_root() / FITTED).resolve()
    if not folder.is_dir():
        return []
    return [str(p) for p in sorted(folder.glob("*/*.toml")) if p.is_file() and not p.is_symlink()]


def _scenario_label(option: str) -> str:
    if option.endswith(".toml"):
        path = Path(option)
        return f"fitted: {path.parent.name} / {path.stem}"
    return option


scenario_names = list_scenarios() + _fitted_scenarios()

c1, c2 = st.columns(2)
with c1:
    st.multiselect("Designs", [CURRENT, *names], key="sweep.designs",
                   help="presets from presets/ and the design of the Design & simulate page; each runs in every scenario")
    st.session_state["sweep.scenarios"] = [n for n in st.session_state.get("sweep.scenarios", [])
                                           if n in scenario_names]
    st.multiselect("Scenarios", scenario_names, key="sweep.scenarios", format_func=_scenario_label,
                   help="dynamics overlays from presets/scenarios/, and the worlds fitted on the Calibrate page with "
                        "their draws: each is one plausible truth")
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
    m1, m2 = st.columns(2)
    m1.number_input("Margin (return units)", key="sweep.margin", min_value=0.0, max_value=1e6, step=10.0,
                    help="the gain over the reference that matters: the verdict gives P(gain > margin); 0 = any gain")
    m2.number_input("Target ± width (0 = 2% of the reference)", key="sweep.half_width", min_value=0.0, max_value=1e6,
                    step=5.0, help="the 95% interval half-width a decision needs: the verdict says how many "
                                   "repetitions reach it, from the observed spread")
with st.expander("What the chosen scenarios assume", expanded=False):
    for name in st.session_state.get("sweep.scenarios", []):
        try:
            st.markdown(f"**{state.md(_scenario_label(name))}**: {state.md(load_scenario(name).description)}")
        except ConfigError as exc:
            st.error(state.md("; ".join(exc.problems)))

schedulers, scheduler_problem = _schedulers()
where_options = [LOCAL, *schedulers]
state.valid_choice("sweep.where", where_options, LOCAL)
w1, w2 = st.columns([3, 3])
with w1:
    st.radio("Where to run", where_options, key="sweep.where", format_func=_where_label,
             help="this server's worker processes, or a Dask cluster the server's operator configured by name "
                  "($BOTS_DASK_SCHEDULERS); the page takes no address")
    if st.session_state.get("sweep.where") == LOCAL:
        st.caption(f"{_local_workers()} worker process(es), one thread each, shared with the other pages' runs.")
    if scheduler_problem:
        st.error(state.md(scheduler_problem))
with w2:
    st.text_input("Sweep name", key="sweep.name", help="the results go into a folder of this name inside the sweeps "
                                                       "folder")
    st.caption(f"Sweeps folder: {state.md(_root())} (set by the server, ${state.SWEEPS_ENV})")


def _sweep():
    """The sweep the form describes, expanded (``ConfigError`` naming every problem)."""
    data = {"name": st.session_state.get("sweep.name") or "sweep", "seed": int(st.session_state.get("sweep.seed", 0)),
            "repetitions": int(st.session_state.get("sweep.reps", 1)),
            "reference": st.session_state.get("sweep.reference"), "methods": list(st.session_state.get("sweep.methods", [])),
            "margin": float(st.session_state.get("sweep.margin") or 0.0),
            "spaces": list(st.session_state.get("sweep.spaces", [])) or ["beta"],
            "scenarios": list(st.session_state.get("sweep.scenarios", [])),
            "designs": [{"name": "current design", "config": state.design_config().to_dict()} if n == CURRENT else
                        {"name": n.removesuffix(".toml"), "preset": n} for n in st.session_state.get("sweep.designs", [])]}
    if float(st.session_state.get("sweep.half_width") or 0.0) > 0:
        data["half_width"] = float(st.session_state["sweep.half_width"])
    text = "# made on the Scenarios page; `bots sweep THIS.toml --out DIR` runs it from the command line\n"
    return sweep_from_dict(data, presets_dir(), "the sweep", text + tomli_w.dumps(data), max_tasks=PAGE_MAX_TASKS)


def _folder_name() -> str:
    name = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in str(st.session_state.get("sweep.name") or ""))
    return name.strip("._") or "sweep"


def _folder() -> Path:
    return _root() / _folder_name()


def _start() -> None:
    try:
        sweep = _sweep()
        where = st.session_state.get("sweep.where") or LOCAL
        if where == LOCAL:
            client = workers.client()
        else:
            known, _ = _schedulers()  # the name is looked up on the server again: only configured ones exist
            if where not in known:
                raise ConfigError([f"Where to run: no scheduler named {where!r} is configured on this server"])
            client = _remote_pool(where, known[where]).client
    except (ConfigError, workers.WorkerError) as exc:
        st.session_state["_sweep_problem"] = state.one_line(exc)
        return
    st.session_state.pop("_sweep_problem", None)
    _root().mkdir(parents=True, exist_ok=True)
    job = runs.SweepJob(sweep=sweep, folder=str(_folder()), client=client,
                        where="this server's worker processes" if where == LOCAL else f"the scheduler {where}")
    state.start_job(state.SWEEP_KEY, job)
    st.session_state["sweep.open"] = _folder_name()


def _stop() -> None:
    state.stop_job(state.SWEEP_KEY, "sweep")


problems = []
try:
    planned = _sweep()
except ConfigError as exc:
    planned, problems = None, exc.problems
job = state.job_of(state.SWEEP_KEY, "sweep")
running = job is not None and job.running
r1, r2, r3 = st.columns([2, 1, 5])
r1.button("Run the sweep", key="btn.sweep_run", type="primary", on_click=_start, disabled=bool(problems) or running)
r2.button("Stop", key="btn.sweep_stop", on_click=_stop, disabled=not running or not state.may_stop(job),
          help="stop after the tasks in flight; what has finished is kept, and Run resumes")
if planned is not None:
    distinct = len({t.key for t in planned.tasks})
    seconds = sum(runs.estimate_seconds(t.config, 1) for t in {t.key: t for t in planned.tasks}.values())
    n_workers = _local_workers()
    r3.caption(f"{len(planned.tasks)} tasks ({distinct} distinct) into {state.md(_folder())}: about "
               f"{jobs.format_duration(seconds / n_workers)} on {n_workers} local worker(s); finished tasks in the "
               "folder are not run again.")
for p in problems:
    st.error(state.md(p))
if st.session_state.get("_sweep_problem"):
    st.error(state.md(st.session_state["_sweep_problem"]))

folders = _sweep_folders()
if folders:
    state.valid_choice("sweep.open", folders, st.session_state.get("sweep.open") if
                       st.session_state.get("sweep.open") in folders else folders[0])
    st.selectbox("Open a sweep folder", folders, key="sweep.open",
                 help=f"the sweep folders in {_root()}: written by this page or by `bots sweep SWEEP.toml --out "
                      f"{_root()}/NAME`")
    if st.query_params.get(FOLDER_PARAM) != st.session_state.get("sweep.open"):
        st.query_params[FOLDER_PARAM] = st.session_state["sweep.open"]


def _results(folder: Path) -> None:
    """The summary, the heatmaps, the per-scenario charts and the downloads of the sweep in ``folder``."""
    try:
        sweep, rows = load_sweep(folder)
    except (FileNotFoundError, ConfigError) as exc:
        st.info(state.md(str(exc) if isinstance(exc, FileNotFoundError) else "; ".join(exc.problems)))
        return
    summary = summary_table(sweep, rows)
    done = sum(r["status"] == "done" for r in rows.values())
    st.markdown(f"**{state.md(sweep.spec.name)}** ({state.md(folder)}): {done} of {len({t.key for t in sweep.tasks})} "
                "distinct tasks done.")
    if sweep.spec.reference:
        st.markdown(f"**Verdict against {state.md(get_method(sweep.spec.reference).label)}** (paired by repetition; "
                    f"margin {sweep.spec.margin:,.1f})")
        st.dataframe(verdict_table(summary), hide_index=True, key="df.sweep.verdict")
        warn = mc_warnings(summary)
        if warn:  # one box, not one per row
            more = f"\n- ... and {len(warn) - 8} more (the report lists them all)" if len(warn) > 8 else ""
            st.warning("**Monte Carlo error** - these rows cannot support a decision yet:\n"
                       + "\n".join(f"- {state.md(w)}" for w in warn[:8]) + more)
    with st.expander("All operating characteristics", expanded=False):
        st.dataframe(report_table(summary), hide_index=True, key="df.sweep.summary")
    picks = design_picks(sweep, rows, summary)
    figs = heatmap_figures(summary, sweep.spec, picks)
    for k, fig in enumerate(figs):
        st.plotly_chart(fig, key=f"chart.sweep.heat.{k}")
    if figs:
        st.caption(state.md(PICKS_NOTE))
    if picks:
        st.dataframe(picks_table(picks, summary), hide_index=True, key="df.sweep.picks")
    elif figs:
        st.caption("One design per method: nothing to pick between; add designs to compare them.")
    d1, d2, d3 = st.columns(3)
    d1.download_button("Summary (CSV)", summary.to_csv(index=False).encode("utf-8"), file_name=f"{sweep.spec.name}.csv",
                       mime="text/csv", key="dl.sweep.csv")
    d3.download_button("Protocol summary (Markdown)", protocol_summary(sweep, summary, picks).encode("utf-8"),
                       file_name=f"{sweep.spec.name}-summary.md", mime="text/markdown", key="dl.sweep.md",
                       help="the study in words: designs, scenarios, verdicts with intervals, picks, caveats")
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
    target = st.session_state.get("sweep.open")
    if target in folders:  # only a folder listed inside the sweeps folder is read
        _results(_root() / target)
    st.caption("From the command line: `bots sweep SWEEP.toml --out DIR` runs the same kind of sweep (examples in "
               "presets/sweeps/), `bots report DIR --out report.html` writes its report, and the folder opens here.")
