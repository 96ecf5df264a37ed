"""Scenarios page under AppTest: a tiny sweep on a local Dask cluster, a CLI sweep folder opened, bad inputs."""

from __future__ import annotations

import io

import pandas as pd
from app_testing import TINY_PRESET, finish_jobs, new_app, table_with, texts

from bots_engine.sweeps.runner import run_sweep
from bots_engine.sweeps.spec import read_sweep


def _tiny(at, tmp_path, reps: int = 1) -> None:
    at.multiselect(key="sweep.designs").set_value([TINY_PRESET])
    at.multiselect(key="sweep.scenarios").set_value(["default", "weak-tailoring"])
    at.multiselect(key="sweep.methods").set_value(["ts-fixed"])
    at.number_input(key="sweep.reps").set_value(reps)
    at.text_input(key="sweep.name").set_value("page").run()
    assert not at.exception, at.exception


def test_a_sweep_from_the_page(monkeypatch, tmp_path, downloads):
    at = new_app(monkeypatch, tmp_path, "views/scenarios.py")
    assert not at.error
    _tiny(at, tmp_path)
    assert any(c.startswith("4 tasks (4 distinct)") for c in texts(at.caption)), texts(at.caption)
    at.button(key="btn.sweep_run").click().run()
    assert not at.exception, at.exception
    finish_jobs(at)
    assert not at.error, texts(at.error)
    table = table_with(at, "share of ceiling")
    assert len(table) == 4 and set(table["method"]) == {"TS(Fixed)", "TS(Update)"}
    assert set(table["scenario"]) == {"default", "weak-tailoring"}
    folder = tmp_path / "sweeps" / "page"
    assert (folder / "results.sqlite").is_file() and (folder / "summary.csv").is_file()
    csv = pd.read_csv(io.BytesIO(downloads["page.csv"]))
    assert len(csv) == 4 and csv["reps_done"].tolist() == [1, 1, 1, 1]
    at.button(key="btn.sweep_report").click().run()
    html = downloads["page-report.html"].decode("utf-8")
    assert "Operating characteristics" in html and "weak-tailoring" in html
    # the second run finds everything done in the folder
    at.button(key="btn.sweep_run").click().run()
    finish_jobs(at)
    from app import jobs

    job = jobs.get(at.session_state["sweep"], "sweep")
    assert job.status == "finished" and job.skipped == 4
    # the verdict against TS(Update): one repetition cannot decide, and the page says so
    verdict = table_with(at, "paired gain (95% interval)")
    assert set(verdict["verdict"]) == {"one repetition: no interval"} and len(verdict) == 2
    box = [w for w in texts(at.warning) if w.startswith("**Monte Carlo error**")]
    assert len(box) == 1 and box[0].count("one repetition cannot tell designs apart") == 2
    assert "One design per method: nothing to pick between; add designs to compare them." in texts(at.caption)
    assert downloads["page-summary.md"].decode("utf-8").startswith("# Scenario study: page")


def test_a_followed_sweep_reopens_its_form_and_results_in_a_new_session(monkeypatch, tmp_path):
    """A reload or a ?sweep= link: the page fills its form from the followed sweep and opens its folder."""
    at = new_app(monkeypatch, tmp_path, "views/scenarios.py")
    _tiny(at, tmp_path, reps=2)
    at.number_input(key="sweep.margin").set_value(25.0).run()
    at.button(key="btn.sweep_run").click().run()
    finish_jobs(at)
    job_id = at.session_state["sweep"]
    fresh = new_app(monkeypatch, tmp_path, "views/scenarios.py")
    fresh.query_params["sweep"] = job_id
    fresh.run()
    assert not fresh.exception
    assert fresh.multiselect(key="sweep.designs").value == [TINY_PRESET]
    assert fresh.multiselect(key="sweep.scenarios").value == ["default", "weak-tailoring"]
    assert fresh.number_input(key="sweep.reps").value == 2 and fresh.number_input(key="sweep.margin").value == 25.0
    assert fresh.selectbox(key="sweep.open").value == "page"
    assert len(table_with(fresh, "share of ceiling")) == 4
    assert fresh.query_params["sweepdir"] == ["page"] or fresh.query_params["sweepdir"] == "page"


def test_a_cli_sweep_folder_opens_on_the_page(monkeypatch, tmp_path):
    src = tmp_path / "s.toml"
    src.write_text('name = "cli"\nrepetitions = 1\nmethods = ["ts-fixed"]\nscenarios = ["short-episodes"]\n'
                   '[[designs]]\nname = "tiny"\npreset = "tiny-demo.toml"\n', encoding="utf-8")
    run_sweep(read_sweep(src), tmp_path / "sweeps" / "cli-out", workers=1)  # `bots sweep --out SWEEPS/cli-out`
    (tmp_path / "elsewhere").mkdir()
    run_sweep(read_sweep(src), tmp_path / "elsewhere" / "other", workers=1)
    at = new_app(monkeypatch, tmp_path, "views/scenarios.py")
    assert at.selectbox(key="sweep.open").options == ["cli-out"]  # only folders inside the sweeps folder
    at.selectbox(key="sweep.open").set_value("cli-out").run()
    assert not at.exception
    table = table_with(at, "share of ceiling")
    assert table["scenario"].tolist() == ["short-episodes", "short-episodes"]
    assert any("cli" in m.value and "2 of 2 distinct tasks done" in m.value for m in at.markdown)


def test_bad_inputs_are_named(monkeypatch, tmp_path):
    at = new_app(monkeypatch, tmp_path, "views/scenarios.py")
    at.multiselect(key="sweep.scenarios").set_value([]).run()
    assert any("scenarios" in e for e in texts(at.error)) and at.button(key="btn.sweep_run").disabled
    at.multiselect(key="sweep.scenarios").set_value(["default"]).run()
    # no control takes a scheduler address or a folder: only the server's workers (and configured names) are offered
    assert at.radio(key="sweep.where").options == ["This server's worker processes"]
    assert [t.key for t in at.text_input] == ["sweep.name"]


def test_a_forged_address_or_folder_in_the_session_reaches_nothing(monkeypatch, tmp_path):
    """Values the old page took (a scheduler address, a sweeps folder, a folder to open) are ignored if sent."""
    at = new_app(monkeypatch, tmp_path, "views/scenarios.py")
    _tiny(at, tmp_path)
    for key in ("sweep.address", "sweep.folder", "sweep.open"):
        at.session_state[key] = str(tmp_path / "elsewhere") if key != "sweep.address" else "tcp://127.0.0.1:9"
    at.session_state["sweep.where"] = "This server's worker processes"
    at.run()
    assert not at.exception, at.exception
    at.button(key="btn.sweep_run").click().run()
    finish_jobs(at)
    assert not at.error, texts(at.error)
    assert (tmp_path / "sweeps" / "page" / "results.sqlite").is_file()
    assert not (tmp_path / "elsewhere").exists()


def test_configured_schedulers_are_offered_by_name_only(monkeypatch, tmp_path):
    at = new_app(monkeypatch, tmp_path, "views/scenarios.py")
    monkeypatch.setenv("BOTS_DASK_SCHEDULERS", "cluster-a=tcp://127.0.0.1:9")
    at.run()
    radio = at.radio(key="sweep.where")
    assert radio.options == ["This server's worker processes", "Configured scheduler: cluster-a"]
    assert "127.0.0.1:9" not in " ".join(texts(at.caption) + texts(at.markdown))
    radio.set_value("cluster-a").run()
    at.multiselect(key="sweep.designs").set_value([TINY_PRESET])
    at.multiselect(key="sweep.methods").set_value(["ts-fixed"])
    at.button(key="btn.sweep_run").click().run()
    assert not at.exception, at.exception
    assert any("no Dask scheduler answered" in e for e in texts(at.error)), texts(at.error)
