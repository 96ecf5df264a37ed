"""My workspace: designs kept per person on the server, opened into the form; the person's runs with share links."""

from __future__ import annotations

import pytest
from app_testing import load_tiny, new_app, run_design, table_with, texts

from app import workspace
from bots_engine.config import StudyConfig
from bots_engine.storage.identity import Person

ADA = Person.from_claims({"iss": "https://idp.example", "sub": "ada", "name": "Ada"})
BOB = Person.from_claims({"iss": "https://idp.example", "sub": "bob", "name": "Bob"})


def test_designs_are_kept_per_person_and_written_whole(tmp_path):
    cfg = StudyConfig.from_toml("presets/tiny-demo.toml")
    saved = workspace.save_design(ADA, "my plan/../x", cfg, tmp_path)
    assert saved.name == "my_plan____x" and saved.path.parent.parent == workspace.folder(ADA, tmp_path)
    assert [s.name for s in workspace.designs(ADA, tmp_path)] == ["my_plan____x"]
    assert workspace.designs(BOB, tmp_path) == []  # Bob's folder is another
    assert workspace.load_design(ADA, "my_plan____x", tmp_path) == cfg
    with pytest.raises(workspace.WorkspaceError, match="no saved design"):
        workspace.load_design(BOB, "my_plan____x", tmp_path)
    with pytest.raises(workspace.WorkspaceError, match="needs a name"):
        workspace.save_design(ADA, "   ", cfg, tmp_path)
    saved.path.write_text("not = [toml", encoding="utf-8")
    with pytest.raises(workspace.WorkspaceError, match="no longer validates"):
        workspace.load_design(ADA, "my_plan____x", tmp_path)
    workspace.delete_design(ADA, "my_plan____x", tmp_path)
    assert workspace.designs(ADA, tmp_path) == []
    assert not list(workspace.folder(ADA, tmp_path).rglob("*.tmp"))  # atomic writes leave nothing behind


def test_workspace_page_saves_opens_and_lists_runs(monkeypatch, tmp_path):
    at = new_app(monkeypatch, tmp_path)
    load_tiny(at)
    run_design(at)
    at.switch_page("views/workspace.py").run()
    assert not at.exception
    assert "No saved designs yet." in texts(at.info)
    at.text_input(key="ws.name").set_value("pilot-a").run()
    at.button(key="btn.ws_save").click().run()
    assert "Saved the current design as pilot-a." in texts(at.success)
    links = table_with(at, "share link (read-only for others)")
    assert list(links["what"]) == ["design"] and links["share link (read-only for others)"][0].startswith("/design?run=")
    # another design in the form, then the saved one opened: the form is the tiny design again, on Design & simulate
    at.switch_page("views/design.py").run()
    at.selectbox(key="design.preset").set_value("default.toml")
    at.button(key="btn.load_preset").click().run()
    assert at.session_state["cfg.name"] != "tiny-demo"
    at.switch_page("views/workspace.py").run()
    at.button(key="btn.ws_open.pilot-a").click().run()
    assert not at.exception
    assert at.session_state["cfg.name"] == "tiny-demo"
    assert any("Opened pilot-a from your workspace." in t for t in texts(at.success))
