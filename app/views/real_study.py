"""Run a study: a real study round by round through the durable study store (``bots_engine.storage``)."""

from __future__ import annotations

import io
import tempfile
import zipfile
from pathlib import Path

import pandas as pd
import streamlit as st

from app import panels, runs, state, workers
from bots_engine.config import ConfigError, StudyConfig
from bots_engine.export import charts
from bots_engine.export import views as V
from bots_engine.methods import METHOD_NAMES, get_method
from bots_engine.storage import StoreError, create_study, export, next_round, record, simulate_round, status
from bots_engine.storage.access import ACTIONS, role_in, set_member
from bots_engine.storage.identity import Person, acting_as, run_as
from bots_engine.storage.ingest import MAX_FILE_BYTES
from bots_engine.storage.store import HEAD_LOG_ENV, REMOVED, ROLES, is_within, study_file_name

MSG_KEY = "real_message"  # (kind, text) shown once after an action
REPORT_KEY = "real_report"  # (db path, IngestReport) of the last record / simulate
EXPORT_KEY = "real_export"  # (file stamp of the db when exported, zip bytes) of the last export
SRC_DESIGN, SRC_PRESET, SRC_UPLOAD = "Current design", "Preset", "Upload a TOML file"

st.title("Run a study")
st.caption("A real study, one round at a time: create a study file from a design, hand each round's assignments and "
           "prior to the study app, then record the cohort's decision log - the next round is proposed from it. The "
           "study file (SQLite) keeps everything; `bots study` on the command line works on the same file.")

state.init_defaults({"study.source": SRC_DESIGN, "study.new_name": "", "study.replace": False, "study.replace_reason": "",
                     "study.allow_missing": False})


def _root() -> Path:
    """The studies folder ($BOTS_STUDIES_DIR or ./studies), set by the server: every study file of this page is in it."""
    return Path(state.studies_folder_default()).expanduser()


def _folder() -> Path:
    """Where this page lists, opens and creates study files: the studies folder only (no page input changes it)."""
    return _root()


def _say(kind: str, text: str) -> None:
    st.session_state[MSG_KEY] = (kind, text)


def _db_path() -> Path | None:
    """The chosen study file - only a plain ``*.db`` file directly in the studies folder, never a link out of it."""
    name = st.session_state.get("study.open")
    if not name or "/" in str(name) or "\\" in str(name) or str(name).startswith("."):
        return None
    path = _folder() / str(name)
    if path.is_symlink() or not is_within(path, _folder()):
        return None
    return path


def _stamp(path: Path) -> tuple[str, int, int]:
    s = path.stat()
    return str(path.resolve()), s.st_mtime_ns, s.st_size


# ----------------------------------------------------------------------------- cached reads (keyed on the file's mtime)
# each entry belongs to the person it was read for (the store checks that person's role on every read)
@st.cache_data(show_spinner=False, max_entries=16)
def _status(path: str, mtime: int, size: int, me: Person) -> dict:
    with acting_as(me):
        return status(path)


@st.cache_data(show_spinner=False, max_entries=512)
def _role(path: str, mtime: int, size: int, me: Person) -> str | None:
    return role_in(path, me)


@st.cache_data(show_spinner=False, max_entries=16)
def _views(path: str, mtime: int, size: int, me: Person):
    with acting_as(me):
        return V.store_round_views(path)


@st.cache_data(show_spinner=False, max_entries=16)
def _final_gp(path: str, mtime: int, size: int, me: Person):
    with acting_as(me):
        return V.store_final_gp(path)


@st.cache_data(show_spinner=False, max_entries=16)
def _round_files(path: str, mtime: int, size: int, me: Person) -> tuple[int, str, bytes, bytes]:
    """The pending round's files (``next_round`` on a pending round rewrites them from the stored proposal)."""
    with tempfile.TemporaryDirectory() as tmp:
        files = workers.run_sync(run_as, me, next_round, path, tmp)
        return files.round_index, files.phase, files.assignments.read_bytes(), files.prior.read_bytes()


# ----------------------------------------------------------------------------- create
def _create() -> None:
    folder = _folder()
    raw = str(st.session_state.get("study.new_name") or "").strip()
    name, problem = study_file_name(raw)
    if name is None:
        _say("error", problem)
        return
    path = folder / name
    if not is_within(path, folder):  # a second lock: the file must stay inside the folder
        _say("error", f"Refusing {raw!r}: the study file must be inside {folder}.")
        return
    source = st.session_state.get("study.source")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        if source == SRC_UPLOAD:
            up = st.session_state.get("upload.toml")
            if up is None:
                _say("error", "Choose a TOML file to upload first.")
                return
            StudyConfig.from_toml_text(up.getvalue(), up.name)  # a clear message for anything that is not a config
            text = up.getvalue().decode("utf-8")
            with tempfile.TemporaryDirectory() as tmp:
                src = Path(tmp) / "config.toml"
                src.write_text(text, encoding="utf-8")
                with acting_as(state.person()):  # the creator owns the study
                    create_study(src, path)  # keeps the uploaded text in the store
        else:
            cfg = state.design_config() if source == SRC_DESIGN else state.preset_config(st.session_state["study.preset"])
            with acting_as(state.person()):
                create_study(cfg, path)
    except (ConfigError, StoreError, OSError, UnicodeDecodeError) as exc:
        _say("error", f"Could not create {name}: {state.one_line(exc)}")
        return
    st.session_state["study.open"] = name
    _say("ok", f"Created {path}" + (f" (the name was made safe: {raw!r} -> {name!r})" if name != raw else "") + ".")


# ----------------------------------------------------------------------------- round actions
def _propose(db: Path) -> None:
    st.session_state.pop(REPORT_KEY, None)
    try:
        with tempfile.TemporaryDirectory() as tmp:  # proposed in a worker process, as `bots study next` would
            files = workers.run_sync(run_as, state.person(), next_round, db, tmp)
        _say("ok", f"Round {files.round_index} ({charts.PHASE_LABELS.get(files.phase, files.phase)}) proposed for "
                   f"participants {files.slots.start}-{files.slots.stop - 1}: download its files below.")
    except (StoreError, ConfigError, OSError, workers.WorkerError) as exc:
        _say("error", state.one_line(exc))


def _simulate(db: Path, pending: int | None) -> None:
    try:
        if pending is None:
            with tempfile.TemporaryDirectory() as tmp:
                workers.run_sync(run_as, state.person(), next_round, db, tmp)
        st.session_state[REPORT_KEY] = (str(db), workers.run_sync(run_as, state.person(), simulate_round, db))
    except (StoreError, ConfigError, OSError, workers.WorkerError) as exc:
        _say("error", state.one_line(exc))


def _record(db: Path, check_only: bool = False) -> None:
    up = st.session_state.get("upload.log")
    if up is None:
        _say("error", "Choose the decision-log CSV file first.")
        return
    if up.size > MAX_FILE_BYTES:
        _say("error", f"{up.name} is {up.size:,} bytes; the limit for a decision log is {MAX_FILE_BYTES:,}.")
        return
    try:
        report = workers.run_sync(run_as, state.person(), record, db, up.getvalue(),
                                  replace=bool(st.session_state.get("study.replace")),
                        allow_missing=bool(st.session_state.get("study.allow_missing")), source_name=up.name,
                        check_only=check_only, reason=str(st.session_state.get("study.replace_reason") or ""))
        st.session_state[REPORT_KEY] = (str(db), report)
    except (StoreError, OSError, workers.WorkerError) as exc:
        _say("error", state.one_line(exc))


def _export(db: Path) -> None:
    try:
        with tempfile.TemporaryDirectory() as tmp:
            with acting_as(state.person()):
                paths = export(db, tmp)
            buf = io.BytesIO()
            with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
                for p in paths:
                    zf.write(p, Path(p).relative_to(tmp).as_posix())
        st.session_state[EXPORT_KEY] = (_stamp(db), buf.getvalue())  # stale as soon as the store changes
    except (StoreError, OSError, workers.WorkerError) as exc:
        _say("error", state.one_line(exc))


def _show_report(db: Path) -> None:
    entry = st.session_state.get(REPORT_KEY)
    if entry is None or entry[0] != str(db):  # a report belongs to the study it was made for
        return
    rep = entry[1]
    if rep.ok:
        st.success(state.md(rep.message))
        for w in rep.warnings[:20]:
            st.warning(state.md(w))
        if len(rep.warnings) > 20:
            st.caption(f"... and {len(rep.warnings) - 20:,} more warning(s)")
    else:
        st.error(state.md(rep.message) or "The decision log was rejected; nothing was recorded.")
        if rep.errors:
            df = pd.DataFrame([{"line": "-" if e.line is None else str(e.line), "column": e.column or "-",
                                "reason": e.reason} for e in rep.errors[:1000]])
            st.dataframe(df, hide_index=True, key="df.study.errors")
            rest = max(rep.error_count, len(rep.errors)) - len(df)
            if rest > 0:
                st.caption(f"... and {rest:,} more error(s)")
        for w in rep.warnings[:20]:
            st.warning(state.md(w))


def _next_step(info: dict) -> str:
    """What to do next, pointing at this page's own buttons (the CLI commands are in ``bots study status``)."""
    if info["complete"]:
        return "the study is complete: download its data with 'Prepare an export' at the bottom of the page."
    pending = info["pending_round"]
    if pending is not None:
        r = next(r for r in info["rounds"] if r["round"] == pending)
        return (f"round {pending} ({charts.PHASE_LABELS.get(r['phase'], r['phase'])}) is running with participants "
                f"{r['slots'][0]}-{r['slots'][1]}: give the study app its assignments.csv and prior.json (below); when "
                "their episodes end, upload the decision log under 'Record the round's decision log' - or rehearse "
                f"the round with 'Simulate round {pending}'.")
    nxt = info["rounds_recorded"]
    return (f"propose round {nxt} with 'Propose round {nxt}' below (or rehearse it with 'Simulate round {nxt}').")


def _replan_start(db: Path, own_space: str) -> None:
    schedules = [t.strip() for t in str(st.session_state.get("study.replan_schedules", "")).split(";") if t.strip()]
    methods = list(st.session_state.get("study.replan_methods", [])) or ["bots-budget"]
    spaces = list(st.session_state.get("study.replan_spaces", []))
    spaces = [] if spaces == [own_space] else spaces  # only the study's own: candidates need not name it
    state.start_job(state.REPLAN_KEY, runs.ReplanJob(db=str(db), schedules=tuple(schedules), methods=tuple(methods),
                                                     spaces=tuple(spaces),
                                                     worlds=int(st.session_state.get("study.replan_worlds", 10))))


def _replan_section(db: Path, info: dict) -> None:
    """Between rounds: compare remaining schedules and methods in the worlds the recorded data allow."""
    st.subheader("Re-plan the remaining rounds")
    if info["complete"] or info["pending_round"] is not None or not info["rounds_recorded"]:
        st.caption("Re-planning works between rounds: after a round is recorded and before the next is proposed.")
        return
    from bots_engine.calibration.replan import study_point

    try:
        point = study_point(db)
    except StoreError as exc:
        st.caption(state.md(state.one_line(exc)))
        return
    sizes = list(point.config.schedule.round_sizes[point.next_round:])
    left = point.participants_left
    state.init_defaults({"study.replan_schedules": ",".join(map(str, sizes)) if sizes else str(left),
                         "study.replan_methods": ["bots-budget", "turbo-qei"], "study.replan_worlds": 10})
    st.caption(f"{left} participants left. The recorded rounds are fitted (as on the Calibrate page); each candidate's "
               "remaining rounds are then simulated in the fitted world and its draws, the recorded rounds kept as "
               "they happened. Nothing is written to the study.")
    c1, c2, c3 = st.columns([3, 3, 1])
    c1.text_input("Remaining schedules", key="study.replan_schedules",
                  help=f"the sizes of the rounds still to come, summing to {left}; several schedules separated by ';' "
                       "(e.g. 10,10,10; 15,15)")
    c2.multiselect("Methods", [m for m in METHOD_NAMES if get_method(m).real_study], key="study.replan_methods",
                   format_func=lambda m: get_method(m).display)
    c3.number_input("Worlds", key="study.replan_worlds", min_value=1, max_value=200, step=1)
    if point.next_round <= 1:  # before the Sobol round no round has points in the space: it may still change
        from bots_engine.storage.amendment import SPACES

        state.init_defaults({"study.replan_spaces": [point.config.policy.space]})
        st.multiselect("Parameter spaces", list(SPACES), key="study.replan_spaces",
                       help="the xTS parameters BO searches from the Sobol round on: beta only, beta and one shared "
                            "sigma, or beta and a sigma per action; the space can change only right after the MRT")
    else:
        st.session_state["study.replan_spaces"] = []
    job = state.job_of(state.REPLAN_KEY, "replan")
    running = job is not None and job.running
    st.button("Compare", key="btn.study_replan", on_click=_replan_start, args=(db, point.config.policy.space),
              disabled=running)
    if running:
        panels.job_progress(state.REPLAN_KEY, "replan", lambda j: j.detail or "starting")
    elif job is not None and job.status == "failed":
        st.error(f"The re-plan failed: {state.md(job.message)}")
    elif job is not None and job.results:
        rows = [{"candidate": r["label"], "remaining participants' mean return": r["remaining_return"]["mean"],
                 "95% of worlds": f"{r['remaining_return']['lo95']:,.1f} to {r['remaining_return']['hi95']:,.1f}",
                 "gain over TS(Update)": r["gain_over_ts_update"]["mean"],
                 "gain, 95% of worlds": f"{r['gain_over_ts_update']['lo95']:+,.1f} to "
                                        f"{r['gain_over_ts_update']['hi95']:+,.1f}"} for r in job.results]
        st.dataframe(pd.DataFrame(rows).sort_values("remaining participants' mean return", ascending=False),
                     hide_index=True, key="df.study.replan",
                     column_config={"remaining participants' mean return": st.column_config.NumberColumn(format="%.1f"),
                                    "gain over TS(Update)": st.column_config.NumberColumn(format="%+.1f")})
        st.caption(f"Each candidate in {job.results[0]['worlds']} worlds (the fitted world and draws from the fit's "
                   "uncertainty), common random numbers. The study keeps its planned schedule unless you adopt one.")
        _adopt_form(db, job, point.next_round)


def _adopt(db: Path, job) -> None:
    from bots_engine.storage.amendment import adopt

    label = st.session_state.get("study.adopt_pick")
    pick = next((r for r in job.results if r["label"] == label), None)
    if pick is None:
        _say("error", "Pick one of the compared candidates to adopt.")
        return
    evidence = {"replan": {"candidates": job.results, "worlds": job.results[0]["worlds"], "seed": job.seed,
                           "picked": label}}
    try:
        a = workers.run_sync(run_as, state.person(), adopt, db, pick["schedule"], pick["method"],
                             st.session_state.get("study.adopt_reason", ""),
                             st.session_state.get("study.adopt_by", ""), evidence, space=pick.get("space"))
    except (StoreError, ConfigError, OSError, workers.WorkerError) as exc:
        _say("error", f"Not adopted: {state.one_line(exc)}")
        return
    _say("ok", f"Adopted from round {a.from_round}: {a.change}. The audit trail records it (amendment "
               f"{a.amendment_id}, by {a.adopted_by}).")


def _adopt_form(db: Path, job, next_round: int) -> None:
    """Adopt one compared candidate as the plan of the remaining rounds (an audited amendment of the study)."""
    if job.next_round != next_round:
        st.caption("The study has moved on since this comparison: compare again to adopt a schedule.")
        return
    st.markdown("**Adopt a candidate as the plan for the remaining rounds**")
    labels = [r["label"] for r in sorted(job.results, key=lambda r: -r["remaining_return"]["mean"])]
    if st.session_state.get("study.adopt_pick") not in labels:
        st.session_state["study.adopt_pick"] = labels[0]
    st.selectbox("Candidate", labels, key="study.adopt_pick",
                 help="the compared candidates, the highest mean remaining return first")
    st.text_area("Reason", key="study.adopt_reason", max_chars=2000,
                 placeholder="e.g. the MRT showed faster disengagement than planned; fewer, larger rounds give the "
                             "remaining participants more benefit in the fitted world and its draws",
                 help="why the plan changes, in words the protocol amendment can quote; stored in the audit trail")
    if state.signed_in() and not st.session_state.get("study.adopt_by"):
        st.session_state["study.adopt_by"] = state.person().name  # the signed-in person, unless typed otherwise
    st.text_input("Adopted by", key="study.adopt_by", max_chars=200, help="who adopts the change (recorded with it; "
                                                                          "the audit event names who signed in too)")
    st.button("Adopt this schedule", key="btn.study_adopt", on_click=_adopt,
              args=(db, job),
              help="the remaining rounds follow it from the next round on; the rounds recorded stay as they happened; "
                   "recorded in the audit trail with the comparison it was judged on")


# ----------------------------------------------------------------------------- page
folder = _folder()
st.caption(f"Study folder: {state.md(folder)} - set by the server (${state.STUDIES_ENV}, else ./studies); study files "
           "are listed, opened and created only there.")
me = state.person()
# signed in: only the studies this person is a member of (with their role); local mode: every study file
roles = {p.name: r for p in (sorted(folder.glob("*.db")) if folder.is_dir() else [])
         if p.is_file() and not p.is_symlink() and (r := _role(*_stamp(p), me)) is not None}
files = sorted(roles)

msg = st.session_state.pop(MSG_KEY, None)
if msg:
    (st.success if msg[0] == "ok" else st.error)(state.md(msg[1]))

c_open, c_new = st.columns(2)
with c_open:
    st.subheader("Open a study")
    if files:
        if st.session_state.get("study.open") not in files:
            st.session_state["study.open"] = files[0]
        st.selectbox("Study file", files, key="study.open", help=f"the *.db files in {folder}")
    else:
        st.session_state.pop("study.open", None)
        st.info(f"No study of yours in {state.md(folder)} yet: create one on the right, or ask a study's owner to add "
                f"you ({state.md(me.email or me.id)})." if me.signed_in else
                f"No study file in {state.md(folder)} yet: create one on the right.")
with c_new:
    st.subheader("Create a study")
    st.radio("From", [SRC_DESIGN, SRC_PRESET, SRC_UPLOAD], key="study.source", horizontal=True,
             help="the design of the Design & simulate page, a preset, or a study TOML file (as `bots run` takes)")
    src = st.session_state.get("study.source")
    if src == SRC_PRESET:
        st.selectbox("Preset", state.preset_names(), key="study.preset")
    elif src == SRC_UPLOAD:
        st.file_uploader("Study TOML", type=["toml"], key="upload.toml")
    else:
        cfg = state.design_config()
        st.caption(f"Current design: {state.md(cfg.name)}, {cfg.optimiser.method}, {cfg.schedule.label}, "
                   f"{cfg.schedule.total_participants} participants.")
    st.text_input("New study file name", key="study.new_name", placeholder="e.g. pilot-2027",
                  help="letters, digits, '.', '-' and '_'; other characters become '_'; .db is added")
    planned, why = study_file_name(st.session_state.get("study.new_name"))
    if planned:
        st.caption(f"The file will be {state.md(folder / planned)}" + (" (it exists already)" if (folder / planned).exists()
                                                               else "") + ".")
    elif st.session_state.get("study.new_name"):
        st.caption(why)
    st.button("Create study file", key="btn.study_create", on_click=_create, type="primary", disabled=planned is None)

def _can(action: str) -> bool:
    """Whether this session's person may do ``action`` in the open study (its role; local mode: everything)."""
    role = roles.get(db.name) if db is not None else None
    return role == "local" or (role is not None and role in ACTIONS[action])


def _set_member(db: Path) -> None:
    who = str(st.session_state.get("study.member_person") or "").strip()
    role = st.session_state.get("study.member_role")
    if not who:
        _say("error", "Give the person: their e-mail address (email:ADDRESS) or the person id sign-in shows.")
        return
    if "@" in who and " " not in who and not who.lower().startswith("email:"):
        who = "email:" + who  # an address typed as it is
    try:
        with acting_as(state.person()):
            set_member(db, who, role, str(st.session_state.get("study.member_name") or "").strip() or None)
    except StoreError as exc:
        _say("error", state.one_line(exc))
        return
    _say("ok", f"{who} is now {role}." if role != REMOVED else f"{who} was removed from the study.")


def _members_section(db: Path, info: dict) -> None:
    rows = info.get("members") or []
    mine = roles.get(db.name)
    st.subheader("Members: who may do what")
    with st.container():
        st.caption("owner: everything, and changes this list; designer: reads, adopts a re-plan; coordinator: reads, "
                   "proposes rounds, records and replaces logs; viewer: reads. Each change is an audit event."
                   + ("" if me.signed_in else " In local single-user mode the roles are not checked: the file system "
                      "decides who may open a study."))
        if rows:
            st.dataframe(pd.DataFrame(rows)[["name", "role", "person"]], hide_index=True, key="df.study.members")
        else:
            st.info("No members yet (a study from before roles): the operator makes someone its owner with "
                    f"`bots study members --db {db.name} --add PERSON --role owner`.")
        if mine is not None and me.signed_in:
            st.caption(f"You are {mine} of this study (you are {state.md(me.id)}).")
        if _can("members"):
            c1, c2, c3 = st.columns([3, 2, 2])
            c1.text_input("Person", key="study.member_person", max_chars=200,
                          placeholder="e.g. bob@example.org, or the id sign-in shows",
                          help="an e-mail address (matched to the address the identity provider verified), or the "
                               "person id 'SUBJECT at ISSUER' sign-in shows in the sidebar")
            c2.selectbox("Role", [*ROLES, REMOVED], key="study.member_role", index=3,
                         format_func=lambda r: "remove from the study" if r == REMOVED else r)
            c3.text_input("Shown as", key="study.member_name", max_chars=80, placeholder="e.g. Bob Hill")
            st.button("Save the member", key="btn.study_member", on_click=_set_member, args=(db,))


db = _db_path()
if db is not None and db.name not in roles:
    db = None  # not a study of this person's: never opened for them
if db is not None and db.is_file():
    stamp = (*_stamp(db), me)
    try:
        info = _status(*stamp)
    except (StoreError, ConfigError) as exc:
        st.error(state.md(state.one_line(exc)))
        st.stop()
    st.divider()
    st.header(f"Study: {state.md(info['name'])}")
    st.caption(f"{state.md(db)} - {info['method']}, {info['space']}, schedule {info['schedule']}, seed {info['seed']}")
    if info["recovered"]:
        st.info("An interrupted write (a crash during the last change) was rolled back when the study was opened: "
                "the study is exactly as it was before that change.")
    (st.success if info["verified"] else st.error)(f"Audit trail {info['audit']}"
                                                   + ("" if info["verified"] else " - the study file may have been "
                                                      "changed outside bots-engine; it is not written to until it "
                                                      "verifies again."))
    if info.get("head"):
        st.caption(f"Audit head `{info['head']}`: keep it outside the study file (the protocol log, an e-mail, "
                   f"${HEAD_LOG_ENV}); `bots study verify --db FILE --against {info['head']}` later detects a rewrite of "
                   "the whole file or a cut of its last events, which no check of the file alone can.")
    if info.get("events"):
        with st.expander(f"Audit trail: who did what ({len(info['events'])} events)"):
            st.dataframe(pd.DataFrame(info["events"]), hide_index=True, key="df.study.events",
                         column_config={"message": st.column_config.TextColumn(width="large")})
    m = st.columns(4)
    m[0].metric("Rounds recorded", f"{info['rounds_recorded']} of {info['rounds_total']}")
    m[1].metric("Participants used", f"{info['participants_used']} of {info['participants_budget']}")
    m[2].metric("Round awaiting data", "none" if info["pending_round"] is None else f"round {info['pending_round']}")
    m[3].metric("Best observed return", "n/a" if info["best_observed"] is None
                else f"{info['best_observed']['return']:,.1f}",
                help="the highest single participant's return in the Sobol / BO / TS rounds")
    best = info["best"]
    if best is not None:
        panels.best_parameters_table(info["space"], best)
    st.info(f"Next step: {_next_step(info)}")
    if info["rounds"]:
        st.dataframe(pd.DataFrame([{"round": r["round"], "phase": charts.PHASE_LABELS.get(r["phase"], r["phase"]),
                                    "participants": f"{r['slots'][0]}-{r['slots'][1]}", "status": r["status"],
                                    "mean return": r["mean_return"], "log file": r["source"],
                                    "proposed": r["proposed"], "recorded": r["recorded"]} for r in info["rounds"]]),
                     hide_index=True, key="df.study.rounds", width="stretch",
                     column_config={"mean return": st.column_config.NumberColumn(format="%.1f"),
                                    "log file": st.column_config.TextColumn(width="medium"),
                                    "proposed": st.column_config.TextColumn(width="medium"),
                                    "recorded": st.column_config.TextColumn(width="medium")})

    for a in info["amendments"]:
        st.caption(f"Amendment {a['id']}, from round {a['from_round']} (adopted {state.md(a['adopted'])} by "
                   f"{state.md(a['adopted_by'])}): {state.md(a['change'])} - {state.md(a['reason'])}")

    st.subheader("This round")
    if not _can("propose"):
        st.info(f"You are {roles.get(db.name)} of this study: you can read it. Proposing rounds and recording logs "
                "is the coordinators'; an owner can change your role (Members, below).")
    elif info["complete"]:
        st.success("The study is complete: every round is recorded. Export its data below.")
    else:
        pending = info["pending_round"]
        nxt = info["rounds_recorded"] if pending is None else pending
        a1, a2 = st.columns(2)
        with a1:
            if pending is None:
                if st.button(f"Propose round {nxt}", key="btn.study_propose", type="primary",
                             help="fit the GP to the data so far and propose the next cohort's parameters"):
                    with st.spinner(f"Proposing round {nxt} ..."):
                        _propose(db)
                    st.rerun()
            else:
                try:
                    r_i, phase, assign, prior = _round_files(*stamp)
                    st.markdown(f"Round {r_i} ({charts.PHASE_LABELS.get(phase, phase)}) is running: give the study app "
                                "its two files.")
                    d1, d2 = st.columns(2)
                    d1.download_button("assignments.csv", assign, file_name=f"round_{r_i}_assignments.csv",
                                       mime="text/csv", key="dl.study.assign",
                                       help="one row per participant slot: the beta and sigma per action to run")
                    d2.download_button("prior.json", prior, file_name=f"round_{r_i}_prior.json",
                                       mime="application/json", key="dl.study.prior",
                                       help="the round's per-action prior, feature names and the xTS rule")
                except (StoreError, OSError, workers.WorkerError) as exc:
                    st.error(state.md(state.one_line(exc)))
        with a2:
            label = f"Simulate round {nxt} (rehearsal)"
            if st.button(label, key="btn.study_simulate",
                         help="simulated participants stand in for the round - for rehearsing a study, not for real "
                              "data (the log is kept next to the study file)"):
                with st.spinner(f"Simulating round {nxt} ..."):
                    _simulate(db, pending)
                st.rerun()
        st.markdown("**Record the round's decision log**")
        st.file_uploader("Decision log (CSV)", type=["csv"], key="upload.log",
                         help=f"one row per participant-day: participant, day, the feature columns, action, reward "
                              f"(probability and disengaged optional); at most {MAX_FILE_BYTES // 2**20} MB")
        o1, o2 = st.columns(2)
        o1.checkbox("Replace the last recorded round", key="study.replace",
                    help="record a corrected log for the last recorded round instead of the pending one")
        o2.checkbox("Allow participants without rows", key="study.allow_missing",
                    help="a participant who never started is recorded with return 0")
        if st.session_state.get("study.replace"):
            st.text_input("Reason for replacing (kept in the audit trail)", key="study.replace_reason", max_chars=500,
                          help="why the recorded data are replaced, e.g. 'the study app's export missed day 9'")
        b1, b2 = st.columns(2)
        if b1.button("Check this log", key="btn.study_check",
                     help="every error and warning (days not logged, participants without rows) as recording would "
                          "give them; nothing is recorded"):
            with st.spinner("Checking the log ..."):
                _record(db, check_only=True)
            st.rerun()
        if b2.button("Record this log", key="btn.study_record", type="primary"):
            with st.spinner("Checking and recording the log ..."):
                _record(db)
            st.rerun()
    _show_report(db)

    st.subheader("Results so far")
    try:
        config, views = _views(*stamp)
        final_gp = _final_gp(*stamp)
    except (StoreError, ConfigError) as exc:
        st.error(state.md(state.one_line(exc)))
        st.stop()
    if not any(v.has_data for v in views):
        st.info("No round has been recorded yet.")
    else:
        tabs = st.tabs(["Returns", "GP posterior", "Trust region", "Proposed parameters", "Distributions"])
        with tabs[0]:
            panels.returns_chart(views, None, None, "study", title="Mean return per round (recorded data)")
        with tabs[1]:
            panels.gp_section(config, views, "study", final_gp)
        with tabs[2]:
            panels.trust_region_section(config, views, "study")
        with tabs[3]:
            panels.proposals_chart(config, views, "study")
        with tabs[4]:
            panels.distributions_chart(views, "study")

    if _can("adopt"):
        _replan_section(db, info)

    _members_section(db, info)

    st.subheader("Export")
    if st.button("Prepare an export (zip)", key="btn.study_export",
                 help="every table, the logs as received and a reproducibility bundle"):
        with st.spinner("Exporting ..."):
            _export(db)
    exp = st.session_state.get(EXPORT_KEY)
    if exp and exp[0] == _stamp(db):
        st.download_button("Download the export", exp[1], file_name=f"{db.stem}-export.zip", mime="application/zip",
                           key="dl.study.export")
elif db is not None:
    st.warning(f"{state.md(db)} no longer exists.")
