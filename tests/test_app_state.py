"""What survives in the dashboard: every page's inputs across page switches, as the browser would show them."""

from __future__ import annotations

import pytest
from app_testing import new_app, open_tab

from app.form import FORM_TAB_KEY, FORM_TABS
from app.pages import PAGES, widget_prefixes

KEPT_PREFIXES = widget_prefixes()  # from the page records, as the app reads them


def _shown(widget):
    """The value the browser shows for a widget redrawn in this run: the value Streamlit sends, else the default.

    Streamlit sends a widget's value only when it was set through ``st.session_state`` in the run that
    draws it (``set_value``); otherwise a freshly mounted widget shows its default - which is what a
    user saw after a page switch before the fix.
    """
    proto = widget.proto
    if getattr(proto, "set_value", False):
        return widget.value
    return "<default>"


def _value_widgets(at) -> list:
    found = []
    for kind in ("number_input", "text_input", "checkbox", "selectbox", "multiselect", "radio", "date_input"):
        found += [w for w in at.get(kind) if isinstance(w.key, str) and w.key.startswith(KEPT_PREFIXES)]
    return found


def _every_value(at, page) -> dict:
    """Each value widget of the page: its value and what the browser shows. The design form draws only its open
    tab, so there each tab is opened in turn (the last one stays open)."""
    found = {}
    for label in (FORM_TABS if page == "views/design.py" else (None,)):
        if label is not None:
            open_tab(at, FORM_TAB_KEY, label)
        found |= {w.key: (w.value, _shown(w)) for w in _value_widgets(at)}
    return found


def _tab_of(key: str) -> str:
    """The design form's tab that holds the widget ``key`` (of those edited below)."""
    for prefix, tab in (("cfg.schedule.", "Schedule"), ("cfg.dynamics.", "Dynamics")):
        if key.startswith(prefix):
            return tab
    return "Method & parameters"


EDITS = {
    "views/design.py": [("number_input", "cfg.schedule.mrt_size", 16), ("text_input", "cfg.schedule.shorthand", "R8B5"),
                        ("checkbox", "cfg.schedule.budget.on", True), ("number_input", "cfg.schedule.budget", 56),
                        ("number_input", "cfg.dynamics.context_noise", 0.7), ("text_input", "cfg.name", "pilot")],
    "views/compare.py": [("multiselect", "cmp.methods", ["bo-qei", "ts-update"]), ("number_input", "cmp.reps", 4),
                         ("number_input", "toy.episodes", 30), ("selectbox", "toy.mdp", 3)],
    "views/real_study.py": [("text_input", "study.new_name", "pilot-2027"), ("radio", "study.source", "Preset")],
    "views/scenarios.py": [("number_input", "sweep.reps", 7), ("multiselect", "sweep.scenarios", ["default"]),
                           ("text_input", "sweep.name", "robust-2027"), ("number_input", "sweep.seed", 5)],
    "views/calibrate.py": [("number_input", "cal.draws", 7), ("number_input", "cal.seed", 3),
                           ("multiselect", "cal.fixed", ["habituation_decay"]),
                           ("radio", "cal.source", "A study's recorded rounds")],
    "views/workspace.py": [("text_input", "ws.name", "my-plan")],
}


def test_every_page_with_inputs_is_checked_and_kept():
    """Each page's record names its inputs' prefix; a page with inputs is in the round-trip test below."""
    with_inputs = {p.view for p in PAGES if p.widget_prefixes}
    assert with_inputs == set(EDITS), with_inputs ^ set(EDITS)


@pytest.mark.parametrize("page", list(EDITS))
def test_every_input_survives_a_page_switch(monkeypatch, tmp_path, page):
    at = new_app(monkeypatch, tmp_path, page=page)
    for kind, key, value in EDITS[page]:
        if page == "views/design.py":
            open_tab(at, FORM_TAB_KEY, _tab_of(key))
        getattr(at, kind)(key=key).set_value(value).run()
        assert not at.exception, at.exception
    before = {k: v for k, (v, _) in _every_value(at, page).items()}
    assert len(before) >= len(EDITS[page])
    for other in ("views/plan.py", "views/method.py", "views/compare.py", "views/design.py"):
        if other != page:
            at.switch_page(other).run()
            assert not at.exception, at.exception
    at.switch_page(page).run()
    assert not at.exception, at.exception
    if page == "views/design.py":
        assert at.session_state[FORM_TAB_KEY] == FORM_TABS[-1]  # the form's open tab is kept too
    after = _every_value(at, page)
    assert set(after) == set(before)
    for _kind, key, value in EDITS[page]:
        assert after[key][0] == value, key
    lost = {k: (before[k], shown) for k, (_, shown) in after.items() if shown != before[k]}
    assert not lost, f"inputs the browser would show reset after a page switch: {lost}"
    if page == "views/design.py":
        assert at.button(key="btn.run").disabled is False  # the kept design is still a valid one
        assert any("8 rounds (R8B5)" in s.value for s in at.success), [s.value for s in at.success]
