"""Session-state helpers shared by the pages: kept widget values, presets, the current design, followed jobs.

Streamlit reruns the page script on every widget interaction. What a page must not lose lives
outside the widgets: the form values in a plain dict re-applied on every run
(:func:`keep_widget_state`), the current design (:func:`design_config`), and the long computations
as background jobs on the server (:mod:`app.jobs`, :mod:`app.runs`) that this session follows by
id - kept in the session *and* in the URL, so that a reload or a shared link finds them again.
"""

from __future__ import annotations

import os
import re
import uuid
from pathlib import Path

import streamlit as st

from app import jobs, pages
from bots_engine.common import presets_dir
from bots_engine.config import ConfigError, StudyConfig
from bots_engine.storage.identity import Person

DEFAULT_PRESET = "default.toml"
STUDIES_ENV = "BOTS_STUDIES_DIR"

DESIGN_KEY = "design_config"  # the last valid StudyConfig of the design form
DESIGN_ERRORS_KEY = "design_errors"
LINK_PROBLEM_KEY = "_link_problem"  # why the URL's design could not be opened (shown once on Design & simulate)
# the ids of the jobs this session follows, in the session and in the URL (?run=..., ?compare=...): app/pages.py
RUN_KEY, COMPARE_KEY, TOY_KEY, SWEEP_KEY = (pages.RUN_JOB.key, pages.COMPARE_JOB.key, pages.TOY_JOB.key,
                                            pages.SWEEP_JOB.key)
CALIBRATE_KEY, REPLAN_KEY, MRT_SIZE_KEY = pages.CALIBRATE_JOB.key, pages.REPLAN_JOB.key, pages.MRT_SIZE_JOB.key
CEILING_KEY, CEILINGS_KEY = pages.CEILING_JOB.key, pages.CEILINGS_JOB.key
SWEEPS_ENV = "BOTS_SWEEPS_DIR"
FORM_STORE = "_widget_values"
WIDGET_PREFIXES = pages.widget_prefixes()  # value widgets only (not buttons, uploads, charts), from the page records


# ----------------------------------------------------------------------------- widget state
def keep_widget_state() -> None:
    """Keep the values of the value widgets (form inputs, selections) across page switches and reruns.

    Streamlit drops a widget's value when a page without that widget is shown, and a widget that is
    drawn again shows its *default* unless its value was set through ``st.session_state`` in the same
    run (the pattern Streamlit documents for multipage apps). So every run first copies the current
    values into a plain dict (``FORM_STORE``), then sets *every* stored value again before any widget
    is drawn: the widgets of the page being shown get their value sent to the browser, and the values
    of the other pages' widgets survive. Buttons, uploads and charts are not kept (their keys use other
    prefixes).
    """
    store = st.session_state.setdefault(FORM_STORE, {})
    for key in list(st.session_state.keys()):
        if isinstance(key, str) and key.startswith(WIDGET_PREFIXES):
            store[key] = st.session_state[key]
    for key, value in store.items():
        st.session_state[key] = value


def remember_widget_state() -> None:
    """Copy the value widgets into ``FORM_STORE`` (at the end of a run)."""
    store = st.session_state.setdefault(FORM_STORE, {})
    for key in list(st.session_state.keys()):
        if isinstance(key, str) and key.startswith(WIDGET_PREFIXES):
            store[key] = st.session_state[key]


def init_defaults(defaults: dict) -> None:
    """Give widgets their first value (once per session; afterwards the user's value stays)."""
    for k, v in defaults.items():
        if k not in st.session_state:
            st.session_state[k] = v


def valid_choice(key: str, options: list, default=None) -> None:
    """Give a select widget ``default`` (else its first option) when it has no value or one that is no longer offered."""
    if st.session_state.get(key) not in options and options:
        st.session_state[key] = options[0] if default is None else default


# ----------------------------------------------------------------------------- presets
def preset_names() -> list[str]:
    """The ``*.toml`` files in the presets folder (``$BOTS_PRESETS_DIR``, else ``presets/``), the default first."""
    return _preset_names(str(presets_dir()))


@st.cache_data(show_spinner=False, ttl=30)  # presets added on disk appear within half a minute
def _preset_names(folder: str) -> list[str]:
    names = sorted(p.name for p in Path(folder).glob("*.toml"))
    return sorted(names, key=lambda n: (n != DEFAULT_PRESET, n))


def preset_config_json(name: str) -> str:
    """The preset's validated config as JSON (``ConfigError`` for a broken preset file)."""
    folder = presets_dir()
    path = (folder / name).resolve()
    if path.parent != folder.resolve():
        raise ConfigError([f"preset {name!r} is not a file in {folder}"])
    if not path.is_file():
        raise ConfigError([f"preset {name!r} does not exist in {folder}"])
    return _preset_json(str(path), path.stat().st_mtime_ns)


@st.cache_data(show_spinner=False, max_entries=64)
def _preset_json(path: str, mtime_ns: int) -> str:
    """Keyed on the file's modification time, so an edited preset is read again."""
    return StudyConfig.from_toml(path).to_json()


def preset_config(name: str) -> StudyConfig:
    return StudyConfig.from_json(preset_config_json(name))


# ----------------------------------------------------------------------------- the current design
def design_config() -> StudyConfig:
    """The design of page 1 (the last valid one), else the default preset."""
    cfg = st.session_state.get(DESIGN_KEY)
    if cfg is None:
        cfg = preset_config(DEFAULT_PRESET)
    return cfg


def design_errors() -> list[str]:
    return list(st.session_state.get(DESIGN_ERRORS_KEY, []))


def set_design(config: StudyConfig | None, errors: list[str]) -> None:
    if config is not None:
        st.session_state[DESIGN_KEY] = config
    st.session_state[DESIGN_ERRORS_KEY] = list(errors)


# ----------------------------------------------------------------------------- background runs
one_line = jobs.one_line


def job_of(key: str, kind: str):
    """The background job this session follows under ``key`` (a job id kept in the session and the URL)."""
    job_id = st.session_state.get(key)
    if job_id is None and key in st.query_params:  # a reload or a shared link: the URL names the job
        job_id = st.query_params.get(key)
        if jobs.get(job_id, kind) is not None:
            st.session_state[key] = job_id
    job = jobs.get(job_id, kind)
    if job is not None:
        jobs.followed_by(job, _streamlit_session())
    return job


def _streamlit_session() -> str | None:
    """This browser connection's Streamlit session id (what the runtime reports as connected or not)."""
    from streamlit.runtime.scriptrunner import get_script_run_ctx

    ctx = get_script_run_ctx()
    return None if ctx is None else ctx.session_id


def follow(key: str, job) -> None:
    """Follow ``job`` from this session (None: follow nothing) and name it in the URL, so a reload finds it."""
    if job is None:
        st.session_state.pop(key, None)
        if key in st.query_params:
            del st.query_params[key]
    else:
        st.session_state[key] = job.id
        st.query_params[key] = job.id


def keep_job_ids_in_url() -> None:
    """Page switches clear the URL's query: put back the ids of the jobs this session follows."""
    for key in (slot.key for slot in pages.job_slots()):
        job_id = st.session_state.get(key)
        if job_id and st.query_params.get(key) != job_id:
            st.query_params[key] = job_id


OPEN_SERVER_ENV = "BOTS_ALLOW_OPEN_SERVER"  # "1": serve on a non-local address without sign-in, knowingly
LOOPBACK = ("127.0.0.1", "localhost", "::1")


def server_address() -> str:
    """The address this Streamlit server listens on (``server.address``; empty means every interface)."""
    return str(st.get_option("server.address") or "")


def open_server_refusal() -> str | None:
    """Why the app refuses to serve (None: it may): a non-local address without sign-in, unless the operator set
    ``$BOTS_ALLOW_OPEN_SERVER=1`` knowing what it exposes."""
    address = server_address()
    if address in LOOPBACK or sign_in_configured() or os.environ.get(OPEN_SERVER_ENV) == "1":
        return None
    shown = address or "every network interface"
    return (f"This server listens on {shown} without sign-in: anyone who reaches it could open, propose and record "
            "every study in its studies folder. Serve it on 127.0.0.1 (the project's .streamlit/config.toml does), "
            "reach it over an SSH tunnel or a proxy with its own sign-in, or - knowing what it exposes - start it "
            f"with {OPEN_SERVER_ENV}=1.")


def sign_in_configured() -> bool:
    """Whether an ``[auth]`` section (OpenID Connect sign-in) is in the server's ``.streamlit/secrets.toml``."""
    try:
        return "auth" in st.secrets
    except Exception:  # noqa: BLE001 - no secrets file at all: not configured
        return False


def sign_in_providers() -> list[str]:
    """The named providers of ``[auth]`` (``[auth.NAME]`` sections with a ``client_id``); [] for one unnamed provider."""
    try:
        auth = st.secrets["auth"]
        return [k for k, v in auth.items() if hasattr(v, "get") and v.get("client_id")]
    except Exception:  # noqa: BLE001 - no secrets: none
        return []


def signed_in() -> bool:
    """Whether sign-in is configured and this browser session has signed in (``st.user``)."""
    if not sign_in_configured():
        return False
    try:
        return bool(st.user.is_logged_in)
    except Exception:  # noqa: BLE001 - no user information in this context (a bare script run)
        return False


def person() -> Person:
    """Who is using this session: the signed-in person (OpenID issuer, subject, name, e-mail from ``st.user``), else
    the local person (the server's operating-system user, or ``$BOTS_ACTOR``) in local single-user mode."""
    if signed_in():
        claims = st.user.to_dict() if hasattr(st.user, "to_dict") else dict(st.user)
        return Person.from_claims(claims)
    return Person.local()


def owner_key() -> str:
    """Whose jobs this session's are: the signed-in person (the same in every tab and after a reload, so a person
    stops their own runs anywhere), else this browser session."""
    return f"person:{person().id}" if signed_in() else session_id()


def session_id() -> str:
    """A random id of this browser session (never in the URL): the owner of the jobs it starts."""
    if "_session_id" not in st.session_state:
        st.session_state["_session_id"] = uuid.uuid4().hex
    return st.session_state["_session_id"]


JOB_REFUSED_KEY = "_job_refused"  # why the last job this session asked for was not started (shown once, any page)


def start_job(key: str, job) -> None:
    """Start ``job`` in the background as this session's (only this session may stop it) and follow it.

    A session with :data:`app.jobs.MAX_RUNNING_PER_SESSION` jobs running gets a message instead
    (``JOB_REFUSED_KEY``, shown at the top of the page by ``main.py``) and keeps following its jobs.
    """
    job.owner = owner_key()
    jobs.followed_by(job, _streamlit_session())
    try:
        follow(key, jobs.register(job))
    except jobs.TooManyJobs as exc:
        st.session_state[JOB_REFUSED_KEY] = f"Not started: {exc}."


def may_stop(job) -> bool:
    """Whether this session may stop ``job``: anyone else who follows its link only reads it."""
    return job is not None and job.may_stop(owner_key())


def stop_job(key: str, kind: str) -> None:
    job = job_of(key, kind)
    if job is not None and job.running and may_stop(job):
        job.request_stop()


_MD_SPECIAL = re.compile(r"([\\`*_{}\[\]()#+\-.!|<>~:$&])")


def md(text) -> str:
    """``text`` (a name, a path, a message holding user input) escaped so that Markdown shows it as typed.

    Streamlit draws titles, captions, messages and ``st.markdown`` as Markdown: an unescaped design
    name could draw an image fetched from anywhere (``![x](https://...)``), a link or an icon.
    """
    return _MD_SPECIAL.sub(r"\\\1", str(text))


READ_ONLY_NOTE = "Started in another browser session: you follow it read-only (only that session can stop it)."


def current_run():
    """The simulated study this session follows (``app.runs.DesignRun``), or None."""
    return job_of(RUN_KEY, "design")


def start_run(config: StudyConfig) -> None:
    from app.runs import DesignRun

    start_job(RUN_KEY, DesignRun(config=config))


def stop_run() -> None:
    stop_job(RUN_KEY, "design")


def clear_run() -> None:
    follow(RUN_KEY, None)


def optimal_for(config: StudyConfig) -> float | None:
    from app.runs import optimal_for as ceiling

    return ceiling(config)


def studies_folder_default() -> str:
    return os.environ.get(STUDIES_ENV) or "studies"


def sweeps_folder_default() -> str:
    return os.environ.get(SWEEPS_ENV) or "sweeps"
