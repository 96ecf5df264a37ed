"""BOTS study designer - the dashboard. Run from the repository root: ``streamlit run app/main.py``.

The entry script sets up the page, keeps form values across page switches and hands over to the
selected page (``st.navigation``). Nothing is computed at import: every page only draws widgets,
and the heavy work runs behind its buttons.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # `streamlit run app/main.py` puts app/ on the path, not the repository root
    sys.path.insert(0, str(ROOT))

import streamlit as st  # noqa: E402

from app import form, jobs, push, state  # noqa: E402
from app.pages import PAGES as RECORDS  # noqa: E402

PAGES = Path(__file__).resolve().parent / "views"  # not "pages/": that folder name turns on the old multipage mode


def _app() -> None:
    """The page: set up, keep the form, navigate, draw the sidebar."""
    # the icon is a file of the app: a Material icon or an emoji would make every browser fetch it from a font host
    st.set_page_config(page_title="BOTS study designer", page_icon=str(Path(__file__).resolve().parent / "favicon.png"),
                       layout="wide")

    refusal = state.open_server_refusal()
    if refusal:  # a non-local address without sign-in: nothing is served until the operator decides
        st.error(refusal)
        st.stop()
    if state.sign_in_configured() and not state.signed_in():
        _sign_in_page()
        st.stop()
    jobs.start_watchdog()  # once per server: work whose every browser tab has closed is stopped
    state.keep_widget_state()
    # a new session starts from the design in the URL (a reload, a shared link) on whichever page it opens
    problem = form.ensure_form_state(state.preset_config(state.DEFAULT_PRESET))
    if problem:
        st.session_state[state.LINK_PROBLEM_KEY] = problem
    if state.DESIGN_KEY not in st.session_state:
        state.set_design(*form.build_config())

    sections: dict[str, list] = {}  # the sidebar, from app/pages.py: one record per page
    for record in RECORDS:
        sections.setdefault(record.section, []).append(
            st.Page(PAGES / record.file, title=record.title, icon=record.icon, url_path=record.url_path,
                    default=record.default))
    design = next(r for r in RECORDS if r.default)
    page = st.navigation(sections)

    if page.title != design.title:
        form.refresh_schedule_table()  # the table editor restarts from the last edited rows on the next visit

    refused = st.session_state.pop(state.JOB_REFUSED_KEY, None)
    if refused:
        st.warning(refused)
    page.run()
    state.remember_widget_state()
    state.keep_job_ids_in_url()
    form.keep_design_in_url(state.design_config())

    def _sidebar_status() -> None:
        run = state.current_run()
        if run is None:
            return
        what = f"Simulated study ({run.config.optimiser.method}, {run.config.schedule.label})"
        if run.running and page.title == design.title:  # (this line is not redrawn here: the page's box is)
            st.caption(f"{what}: running - its progress is on this page.")
            return
        if run.running:
            push.watch(run)  # (in its fragment: redrawn when the run changes, its end included)
        st.caption(f"{what}: {run.label()}")
        if run.running:
            st.caption("It goes on while you look at other pages; its results are on Design & simulate.")

    with st.sidebar:
        st.caption("BOTS: batch Bayesian optimisation of an extended Thompson sampler, for adaptive health-intervention "
                   "studies run in rounds under a participant budget.")
        if state.signed_in():
            me = state.person()
            st.caption(f"Signed in as **{state.md(me.name)}**" + (f" ({state.md(me.email)})" if me.email else "")
                       + ". Your runs and comparisons are yours; the studies listed are those you are a member of.")
            st.button("Sign out", key="btn.sign_out", on_click=st.logout)
        elif not state.sign_in_configured() and state.server_address() in state.LOOPBACK:
            st.caption("Local, single-user mode: no sign-in is configured, so this server answers on this computer "
                       "only (127.0.0.1, set in .streamlit/config.toml). Anyone who can reach it can open every study "
                       "in its studies folder.")
        elif not state.sign_in_configured():
            st.caption(f"Open server without sign-in ({state.OPEN_SERVER_ENV}=1): anyone who reaches "
                       f"{state.server_address() or 'this server'} can open, propose and record every study here.")
        followed = state.current_run()
        # while a run goes on, the sidebar's line is redrawn when it changes - on the other pages: Design & simulate
        # has the run's own progress box, whose end redraws the whole page, this line with it
        live = followed is not None and followed.running and page.title != design.title
        (st.fragment(_sidebar_status, run_every=push.every(followed)) if live else _sidebar_status)()


def _sign_in_page() -> None:
    """Sign-in is configured (``[auth]`` in secrets.toml) and this session has not signed in: nothing else is served."""
    st.title("BOTS study designer")
    st.write("This server is shared by a study team: sign in to open your designs, your runs and the studies you are a "
             "member of.")
    providers = state.sign_in_providers()
    if len(providers) <= 1:
        st.button("Sign in", key="btn.sign_in", type="primary", on_click=st.login, args=tuple(providers))
    else:
        for name in providers:
            st.button(f"Sign in with {name}", key=f"btn.sign_in.{name}", on_click=st.login, args=(name,))


# A worker process the server's Dask cluster spawns (a restarted one, say) re-imports the parent's __main__ -
# this script, while Streamlit runs it - as "__mp_main__": it must draw nothing there.
if __name__ != "__mp_main__":
    _app()
