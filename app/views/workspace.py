"""My workspace: the designs this person keeps on the server, and their runs and comparisons, with share links."""

from __future__ import annotations

import time
from urllib.parse import urlsplit

import pandas as pd
import streamlit as st

from app import form, jobs, pages, state, workspace
from bots_engine.config import ConfigError

st.title("My workspace")
me = state.person()
if me.signed_in:
    st.caption(f"Yours only: {state.md(me.name)} ({state.md(me.id)}). Other people see their own workspace; what you "
               "share is a link, which they open for reading.")
else:
    st.caption(f"Local, single-user mode: the workspace of {state.md(me.name)} (the server's user). With sign-in "
               "configured, each person has their own.")

MSG_KEY = "_workspace_message"


def _say(kind: str, text: str) -> None:
    st.session_state[MSG_KEY] = (kind, text)


def _save() -> None:
    name = str(st.session_state.get("ws.name") or "").strip() or state.design_config().name
    try:
        saved = workspace.save_design(me, name, state.design_config())
    except (workspace.WorkspaceError, OSError) as exc:
        _say("error", f"Not saved: {state.one_line(exc)}")
        return
    _say("ok", f"Saved the current design as {saved.name}.")


def _open(name: str) -> None:
    try:
        form.load_config_into_form(workspace.load_design(me, name))
    except (workspace.WorkspaceError, ConfigError, OSError) as exc:
        _say("error", state.one_line(exc))
        return
    st.session_state["_preset_message"] = ("ok", f"Opened {name} from your workspace.")
    st.session_state["_ws_switch"] = True


def _delete(name: str) -> None:
    try:
        workspace.delete_design(me, name)
    except (workspace.WorkspaceError, OSError) as exc:
        _say("error", state.one_line(exc))
        return
    _say("ok", f"Deleted {name} from your workspace.")


if st.session_state.pop("_ws_switch", False):
    st.switch_page(f"views/{pages.page('design.py').file}")

msg = st.session_state.pop(MSG_KEY, None)
if msg:
    (st.success if msg[0] == "ok" else st.error)(state.md(msg[1]))

st.subheader("Saved designs")
current = state.design_config()
c1, c2 = st.columns([3, 1])
c1.text_input("Save the current design as", key="ws.name", max_chars=workspace.MAX_NAME, placeholder=current.name,
              help="letters, digits, '-' and '_' (others become '_'); a design of the same name is replaced")
c2.button("Save to my workspace", key="btn.ws_save", on_click=_save, disabled=bool(state.design_errors()),
          help="the design as the Design & simulate page has it now (it must be valid)")
saved = workspace.designs(me)
if not saved:
    st.info("No saved designs yet.")
for s in saved:
    r = st.columns([4, 2, 1, 1])
    r[0].markdown(f"**{state.md(s.name)}**")
    r[1].caption(time.strftime("saved %Y-%m-%d %H:%M UTC", time.gmtime(s.saved)))
    r[2].button("Open", key=f"btn.ws_open.{s.name}", on_click=_open, args=(s.name,),
                help="fill the Design & simulate form with it")
    r[3].button("Delete", key=f"btn.ws_delete.{s.name}", on_click=_delete, args=(s.name,))

st.subheader("Runs and comparisons")
slot_of = {slot.kind: (slot.key, rec.url_path) for rec in pages.PAGES for slot in rec.jobs}
mine = jobs.kept(state.owner_key())  # in memory or on disk, the newest first
if not mine:
    st.info("None on this server now: runs and comparisons you start appear here (kept "
            f"{jobs.KEEP_FINISHED_S / 3600:.0f} h after they finish).")
else:
    base = ""
    try:
        parts = urlsplit(str(st.context.url or ""))
        base = f"{parts.scheme}://{parts.netloc}" if parts.scheme and parts.netloc else ""
    except Exception:  # noqa: BLE001 - no request context (a bare run): relative links
        base = ""
    rows = []
    for j in mine:
        key, path = slot_of.get(j.kind, ("run", "design"))
        rows.append({"what": j.kind, "status": j.status, "progress": f"{j.done} of {j.total}",
                     "started": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(j.started)),
                     "share link (read-only for others)": f"{base}/{path}?{key}={j.id}"})
    st.dataframe(pd.DataFrame(rows), hide_index=True, key="df.ws.jobs",
                 column_config={"share link (read-only for others)": st.column_config.LinkColumn(width="large")})
    st.caption("A link opens the run on its page; anyone else who opens it follows it read-only (only you can stop "
               "it). A design is shared the same way: the Design & simulate page's address carries the whole design.")
