"""Run-a-study page under AppTest: create a store in tmp_path, simulate rounds, propose, upload logs."""

from __future__ import annotations

import shutil
from pathlib import Path

from app_testing import TINY_PRESET, chart_titled, metric, new_app, table_with, texts, tiny_config, trace_names

from bots_engine.storage import create_study, record, simulate_round, status
from bots_engine.storage.store import study_file_name


def _create(at, name: str) -> None:
    at.radio(key="study.source").set_value("Preset").run()
    at.selectbox(key="study.preset").set_value(TINY_PRESET)
    at.text_input(key="study.new_name").set_value(name).run()
    at.button(key="btn.study_create").click().run()
    assert not at.exception


def _simulate(at) -> None:
    at.button(key="btn.study_simulate").click().run()
    assert not at.exception, at.exception


def _bad_log_for_pending_round(db, tmp_path) -> bytes:
    """A decision log for the pending round with one bad row (action 7 on line 5), made on a copy of the store."""
    copy = tmp_path / "copy" / db.name
    copy.parent.mkdir()
    shutil.copyfile(db, copy)
    rep = simulate_round(copy)
    assert rep.ok
    lines = (copy.parent / f"{copy.name}.logs" / f"round_{rep.round_index}.csv").read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[4].split(",")
    cells[header.index("action")] = "7"
    lines[4] = ",".join(cells)
    return ("\n".join(lines) + "\n").encode("utf-8")


def test_create_simulate_and_record(monkeypatch, tmp_path):
    at = new_app(monkeypatch, tmp_path, "views/real_study.py")
    studies = tmp_path / "studies"
    assert any(str(studies) in c and "set by the server" in c for c in texts(at.caption)), texts(at.caption)
    assert not [t for t in at.text_input if t.key == "study.folder"]  # no page control moves the studies folder
    # a name with folder parts is refused, not silently cut down: the page says why before anything is made
    at.text_input(key="study.new_name").set_value("pilot 2027/../x").run()
    assert at.button(key="btn.study_create").disabled
    assert any("folder separator" in c for c in texts(at.caption))
    for hostile in ("../escape/pilot 2027", "a\\b", "..", "x/y.db"):
        assert study_file_name(hostile)[0] is None
    assert study_file_name("pilot-2027") == ("pilot-2027.db", "") and study_file_name("trial.db")[0] == "trial.db"
    assert not list(tmp_path.rglob("*.db")) and not (tmp_path / "escape").exists()
    # a name with a space: the page says what the file will be called, then makes it
    at.text_input(key="study.new_name").set_value("pilot 2027").run()
    assert any(c.startswith(f"The file will be {studies / 'pilot_2027.db'}") for c in texts(at.caption))
    _create(at, "pilot 2027")
    db = studies / "pilot_2027.db"
    assert db.is_file()
    assert any("made safe" in s for s in texts(at.success))
    assert at.selectbox(key="study.open").value == "pilot_2027.db"
    assert metric(at, "Rounds recorded") == "0 of 4"
    # the next step points at this page's buttons, not at command lines
    step = next(i for i in texts(at.info) if i.startswith("Next step"))
    assert "Propose round 0" in step and "bots study" not in step

    _simulate(at)  # round 0 (MRT): proposed and simulated
    assert any(s.startswith("recorded round 0 (mrt)") for s in texts(at.success))
    _simulate(at)  # round 1 (Sobol)
    info = status(db)
    assert metric(at, "Rounds recorded") == f"{info['rounds_recorded']} of {info['rounds_total']}" == "2 of 4"
    assert metric(at, "Participants used") == "8 of 14"
    best = table_with(at, "mean return (estimate)")
    iv = info["best"]["interval"]
    assert best["mean return (estimate)"][0] == iv["estimate"]
    assert (best["95% interval, low"][0], best["95% interval, high"][0]) == (iv["lower"], iv["upper"])
    assert {"β₁", "β₂", "β₃"} <= set(best.columns)
    # the charts rebuilt from the store
    names = trace_names(chart_titled(at, "Mean return per round (recorded data)"))
    assert names == ["mean return of the round", "MRT round", "Sobol round", "study-average return so far"]
    assert chart_titled(at, "GP posterior mean ± 2 sd through the best point")
    assert chart_titled(at, "Participant returns and disengagement by round")

    # propose round 2: its files can be downloaded
    at.button(key="btn.study_propose").click().run()
    assert not at.exception
    assert {b.key for b in at.download_button} >= {"dl.study.assign", "dl.study.prior"}
    assert metric(at, "Round awaiting data") == "round 2"

    # a log with one bad row is rejected row by row; nothing is recorded
    bad = _bad_log_for_pending_round(db, tmp_path)
    probe = tmp_path / "probe" / db.name
    probe.parent.mkdir()
    shutil.copyfile(db, probe)
    want = record(probe, bad, source_name="round2.csv")
    assert not want.ok and want.errors
    at.file_uploader(key="upload.log").set_value(("round2.csv", bad, "text/csv"))
    at.button(key="btn.study_check").click().run()  # checking only gives the same report, and records nothing
    assert not at.exception
    assert want.message in texts(at.error) and metric(at, "Rounds recorded") == "2 of 4"
    at.button(key="btn.study_record").click().run()
    assert not at.exception
    assert want.message in texts(at.error)
    errors = table_with(at, "reason")
    assert errors.to_dict("records") == [{"line": str(e.line), "column": e.column, "reason": e.reason}
                                         for e in want.errors]
    assert metric(at, "Rounds recorded") == "2 of 4"

    # nothing was recorded, so the round can still be simulated (rehearsal) and recorded
    _simulate(at)
    assert any(s.startswith("recorded round 2 (bo)") for s in texts(at.success))
    assert metric(at, "Rounds recorded") == "3 of 4"
    at.select_slider(key="study.gp_round").set_value("round 2").run()
    contour = trace_names(chart_titled(at, "GP posterior mean over β₁ and β₂ (round 2)"))
    assert "trust region" in contour
    legend = next(c for c in texts(at.caption) if "Dots: evaluated participants" in c)
    assert ("red box and star" in legend) == ("trust region" in contour)  # the caption names only what is drawn
    assert ("crosses" in legend) == ("proposed in this round" in contour)

    # replacing the last recorded round's data needs a reason, which the audit trail keeps
    import sqlite3

    with sqlite3.connect(db) as c:
        recorded = c.execute("SELECT content FROM sources WHERE round_index = 2 AND active = 1").fetchone()[0]
    corrected = recorded + b"\n"  # the same rows: a different file
    at.checkbox(key="study.replace").check().run()
    at.file_uploader(key="upload.log").set_value(("round2-corrected.csv", corrected, "text/csv"))
    at.button(key="btn.study_record").click().run()
    assert any("a replace needs a reason" in e for e in texts(at.error)), texts(at.error)
    at.text_input(key="study.replace_reason").set_value("the app's export was re-run").run()
    at.button(key="btn.study_record").click().run()
    assert not at.exception
    assert any("replaced the data of round 2" in t for t in texts(at.success)), texts(at.success)
    with sqlite3.connect(db) as c:
        (message,) = c.execute("SELECT message FROM events WHERE kind = 'replace'").fetchone()
    assert message.endswith("; reason: the app's export was re-run")


def test_upload_toml_and_errors(monkeypatch, tmp_path):
    at = new_app(monkeypatch, tmp_path, "views/real_study.py")
    at.radio(key="study.source").set_value("Upload a TOML file").run()
    at.file_uploader(key="upload.toml").set_value(("bad.toml", b'name = "x"\n[schedule]\nmrt_size = 0\n',
                                                    "application/toml"))
    at.text_input(key="study.new_name").set_value("bad").run()
    at.button(key="btn.study_create").click().run()
    assert not at.exception
    assert any("schedule.mrt_size: Input should be greater than or equal to 1" in e for e in texts(at.error))
    assert not (tmp_path / "studies" / "bad.db").exists()

    tiny = (Path(__file__).resolve().parent.parent / "presets" / TINY_PRESET).read_bytes()
    at.file_uploader(key="upload.toml").set_value(("ok.toml", tiny, "application/toml"))
    at.text_input(key="study.new_name").set_value("from-upload").run()
    at.button(key="btn.study_create").click().run()
    assert (tmp_path / "studies" / "from-upload.db").is_file()
    # creating it again is refused by the store, with its message
    at.button(key="btn.study_create").click().run()
    assert any("already exists" in e for e in texts(at.error))

    # a deep-RL method cannot run a real study: the engine's message
    at.file_uploader(key="upload.toml").set_value(("rl.toml", b'[optimiser]\nmethod = "dqn"\n', "application/toml"))
    at.text_input(key="study.new_name").set_value("rl").run()
    at.button(key="btn.study_create").click().run()
    assert any("deep-RL baseline" in e for e in texts(at.error))
    assert sorted(p.name for p in (tmp_path / "studies").glob("*.db")) == ["from-upload.db"]
    info = status(tmp_path / "studies" / "from-upload.db")
    assert info["name"] == "tiny-demo" and info["rounds_recorded"] == 0


def test_export_and_report_follow_their_study(monkeypatch, tmp_path):
    at = new_app(monkeypatch, tmp_path, "views/real_study.py")
    _create(at, "first")
    _simulate(at)
    assert any(s.startswith("recorded round 0 (mrt)") for s in texts(at.success))
    at.button(key="btn.study_export").click().run()
    assert "dl.study.export" in {b.key for b in at.download_button}
    _simulate(at)  # the store changes: the zip made before no longer describes it
    assert "dl.study.export" not in {b.key for b in at.download_button}
    assert any(s.startswith("recorded round 1 (sobol)") for s in texts(at.success))
    _create(at, "second")  # another study: the first one's report is not shown under it
    assert at.selectbox(key="study.open").value == "second.db"
    assert not any(s.startswith("recorded round") for s in texts(at.success))


def test_damaged_and_altered_study_files_are_messages_and_never_written(monkeypatch, tmp_path):
    import os
    import sqlite3

    at = new_app(monkeypatch, tmp_path, "views/real_study.py")
    _create(at, "good")
    studies = tmp_path / "studies"
    good = studies / "good.db"
    assert any("Audit trail verified" in s for s in texts(at.success))
    from bots_engine import storage

    head = storage.status(good)["head"]  # the head to keep outside the file, on the page
    assert any(c.startswith(f"Audit head `{head}`") for c in texts(at.caption)), texts(at.caption)
    trail = table_with(at, "actor")  # who did what
    assert trail["actor"].tolist() == [e["actor"] for e in storage.status(good)["events"]]
    assert trail["kind"].tolist()[0] == "create"
    # an altered copy: readable, shown as NOT verified, and simulate-round refuses to write to it
    altered = studies / "altered.db"
    shutil.copyfile(good, altered)
    with sqlite3.connect(altered) as c:
        c.execute("UPDATE study SET name = 'someone else'")
    at.run()  # the page lists the new file
    at.selectbox(key="study.open").set_value("altered.db").run()
    assert not at.exception
    assert any("NOT verified" in e for e in texts(at.error))
    before = altered.read_bytes()
    _simulate(at)
    assert any("does not verify" in e and "nothing was written" in e for e in texts(at.error))
    assert altered.read_bytes() == before
    # a malformed file: one message naming it, no traceback
    data = bytearray(good.read_bytes())
    data[100:4096] = os.urandom(3996)
    (studies / "broken.db").write_bytes(bytes(data))
    at.run()
    at.selectbox(key="study.open").set_value("broken.db").run()
    assert not at.exception
    assert any("broken.db" in e for e in texts(at.error))


def test_the_study_folder_is_confined_to_the_studies_root(monkeypatch, tmp_path):
    """The server's studies folder is the only one: a forged folder, file name or link from a client reaches nothing."""
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    create_study(tiny_config(), elsewhere / "secret.db")
    studies = tmp_path / "studies"
    studies.mkdir()
    (studies / "link.db").symlink_to(elsewhere / "secret.db")  # a link in the folder is not followed
    at = new_app(monkeypatch, tmp_path, "views/real_study.py")
    at.session_state["study.folder"] = str(elsewhere)  # what the old page's text box and checkbox took
    at.session_state["study.outside_ok"] = True
    at.run()
    assert not at.exception, at.exception
    assert not [s for s in at.selectbox if s.key == "study.open"]  # secret.db and the link are not listed
    for forged in (str(elsewhere / "secret.db"), "../elsewhere/secret.db", "link.db"):
        at.session_state["study.open"] = forged
        at.run()
        assert not at.exception, at.exception
        assert not any("secret" in h.value for h in at.header), forged
    at.radio(key="study.source").set_value("Preset").run()
    at.selectbox(key="study.preset").set_value(TINY_PRESET)
    at.text_input(key="study.new_name").set_value("x").run()
    at.button(key="btn.study_create").click().run()
    assert (studies / "x.db").is_file() and not (elsewhere / "x.db").exists()
