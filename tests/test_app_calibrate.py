"""The Calibrate page: fit a study's recorded MRT in the background, see the verdict, send the world on."""

from __future__ import annotations

import tomllib
from pathlib import Path

from app_testing import finish_jobs, new_app, texts
from storage_testing import mrt_study


def _study(folder: Path) -> Path:
    return mrt_study(folder, 'name = "pilot"\n[schedule]\nmrt_size = 16\nsobol_size = 4\nbatch_sizes = [4]\n'
                             'episode_length = 30\n[dynamics]\nvariant = "stochastic"\n')


def test_the_calibrate_page_fits_a_study_and_sends_its_world_on(monkeypatch, tmp_path):
    _study(tmp_path / "studies")
    at = new_app(monkeypatch, tmp_path, page="views/calibrate.py")
    assert "Calibrate the simulator" in " ".join(t.value for t in at.title)
    assert any("from the current design (Design & simulate): deterministic variant" in c for c in texts(at.caption))
    at.radio(key="cal.source").set_value("A study's recorded rounds").run()
    assert at.selectbox(key="cal.study").value == "pilot.db"
    assert any("from the study's own config: stochastic variant (uniform noise), 30 days" in c
               for c in texts(at.caption)), texts(at.caption)
    at.number_input(key="cal.draws").set_value(4).run()
    at.button(key="btn.cal_fit").click().run()
    assert not at.exception, at.exception
    finish_jobs(at)
    heads = " ".join(texts(at.subheader))
    assert "Verdict: the model" in heads, heads
    table = at.dataframe[0].value
    assert {"parameter", "estimate", "95% interval", "identified"} <= set(table.columns) and len(table) == 12
    assert len([c for c in at.get("plotly_chart")]) == 7
    # the inputs survive a page switch
    at.switch_page("views/method.py").run()
    at.switch_page("views/calibrate.py").run()
    assert at.number_input(key="cal.draws").value == 4 and at.radio(key="cal.source").value.startswith("A study")
    # the draws go to the Scenarios page, as files of the sweeps folder
    at.button(key="btn.cal_scenarios").click().run()
    assert not at.exception, at.exception
    written = sorted((tmp_path / "sweeps" / "fitted").glob("*/*.toml"))
    assert [p.name for p in written] == ["draw-01.toml", "draw-02.toml", "draw-03.toml", "draw-04.toml", "fitted.toml"]
    at.switch_page("views/scenarios.py").run()
    assert not at.exception, at.exception
    chosen = at.multiselect(key="sweep.scenarios").value
    assert len(chosen) == 5 and all(c.endswith(".toml") for c in chosen)
    # the fitted world opens on Design & simulate
    at.switch_page("views/calibrate.py").run()
    at.button(key="btn.cal_design").click().run()
    assert not at.exception, at.exception
    from app import state

    design = at.session_state[state.DESIGN_KEY]
    fitted = tomllib.loads((written[-1]).read_text())["dynamics"]
    assert "(fitted-pilot)" in design.name
    assert design.dynamics.generic_reward == fitted["generic_reward"]
    assert design.dynamics.habituation_increment == fitted["habituation_increment"]

def test_the_calibrate_page_asks_for_data_first(monkeypatch, tmp_path):
    at = new_app(monkeypatch, tmp_path, page="views/calibrate.py")
    at.button(key="btn.cal_fit").click().run()
    assert any("Choose a decision log" in e for e in texts(at.error))
    at.radio(key="cal.source").set_value("A study's recorded rounds").run()
    assert any("No study file" in i for i in texts(at.info))


def test_a_real_study_is_replanned_between_rounds(monkeypatch, tmp_path):
    db = mrt_study(tmp_path / "studies")
    before = db.read_bytes()
    at = new_app(monkeypatch, tmp_path, page="views/real_study.py")
    assert at.text_input(key="study.replan_schedules").value == "4,4,4"
    at.text_input(key="study.replan_schedules").set_value("4,4,4; 8,4").run()
    at.multiselect(key="study.replan_methods").set_value(["bots-budget", "ts-fixed"]).run()
    at.number_input(key="study.replan_worlds").set_value(2).run()
    at.button(key="btn.study_replan").click().run()
    finish_jobs(at)
    table = next(d.value for d in at.dataframe if "gain over TS(Update)" in d.value.columns)
    assert len(table) == 4 and table["remaining participants' mean return"].notna().all()
    assert db.read_bytes() == before  # nothing was written to the study
    # adopting one: refused without a reason (nothing written), then an audited amendment
    pick = "BOTS-Budget, rounds of 8, 4"
    assert pick in at.selectbox(key="study.adopt_pick").options
    at.selectbox(key="study.adopt_pick").set_value(pick).run()
    at.text_input(key="study.adopt_by").set_value("A. Statistician").run()
    at.button(key="btn.study_adopt").click().run()
    assert any("Not adopted" in e and "reason: say why the plan changes" in e for e in texts(at.error)), texts(at.error)
    assert db.read_bytes() == before
    at.text_area(key="study.adopt_reason").set_value("The MRT shows faster disengagement: a larger Sobol round.").run()
    at.button(key="btn.study_adopt").click().run()
    assert not at.exception, at.exception
    assert any("Adopted from round 1: the remaining rounds 4, 4, 4 become 8, 4" in s for s in texts(at.success)), \
        texts(at.success)
    assert any("Amendment 1, from round 1" in c and "A. Statistician" in c for c in texts(at.caption))
    from bots_engine import storage

    st = storage.status(db)
    assert st["verified"] and [a["from_round"] for a in st["amendments"]] == [1] and st["rounds_total"] == 3
    assert st["participants_budget"] == 24
    # adopting the plan in force again is refused, nothing written
    after = db.read_bytes()
    at.button(key="btn.study_adopt").click().run()
    assert any("this is the plan already in force" in e for e in texts(at.error)), texts(at.error)
    assert db.read_bytes() == after


def test_right_after_the_mrt_the_replan_compares_parameter_spaces_and_one_is_adopted(monkeypatch, tmp_path):
    db = mrt_study(tmp_path / "studies")
    at = new_app(monkeypatch, tmp_path, page="views/real_study.py")
    assert at.multiselect(key="study.replan_spaces").value == ["beta"]
    at.multiselect(key="study.replan_methods").set_value(["bots-budget"]).run()
    at.multiselect(key="study.replan_spaces").set_value(["beta", "beta+sigma"]).run()
    at.number_input(key="study.replan_worlds").set_value(1).run()
    at.button(key="btn.study_replan").click().run()
    finish_jobs(at)
    table = next(d.value for d in at.dataframe if "gain over TS(Update)" in d.value.columns)
    assert sorted(table["candidate"]) == ["BOTS-Budget, rounds of 4, 4, 4, space beta",
                                          "BOTS-Budget, rounds of 4, 4, 4, space beta+sigma"]
    at.selectbox(key="study.adopt_pick").set_value("BOTS-Budget, rounds of 4, 4, 4, space beta+sigma").run()
    at.text_area(key="study.adopt_reason").set_value("A shared sigma is worth searching.").run()
    at.text_input(key="study.adopt_by").set_value("me").run()
    at.button(key="btn.study_adopt").click().run()
    assert not at.exception, at.exception
    assert any("the parameter space beta becomes beta+sigma" in s for s in texts(at.success)), texts(at.success)
    from bots_engine import storage

    assert storage.status(db)["space"] == "beta+sigma"


def test_the_design_page_says_how_big_the_mrt_must_be(monkeypatch, tmp_path):
    at = new_app(monkeypatch, tmp_path, page="views/design.py")
    at.text_input(key="mrt.sizes").set_value("6,x").run()
    assert any("MRT sizes: give participant counts" in e for e in texts(at.error)), texts(at.error)
    assert at.button(key="btn.mrt_size").disabled
    at.text_input(key="mrt.sizes").set_value("12,6").run()
    at.number_input(key="mrt.reps").set_value(2).run()
    at.number_input(key="mrt.target_power").set_value(0.05).run()
    at.number_input(key="mrt.target_identified").set_value(0.05).run()
    at.button(key="btn.mrt_size").click().run()
    assert not at.exception, at.exception
    finish_jobs(at)
    table = next(d.value for d in at.dataframe if "power (simulated)" in d.value.columns)
    assert table["participants"].tolist() == [6, 12] and table["power (simulated)"].between(0, 1).all()
    assert any("The smallest size meeting power 5%" in s for s in texts(at.success)), texts(at.success)
    assert any(c.key == "chart.design.mrt_size" for c in at.get("plotly_chart"))
    # the inputs survive a page switch
    at.switch_page("views/method.py").run()
    at.switch_page("views/design.py").run()
    assert at.text_input(key="mrt.sizes").value == "12,6" and at.number_input(key="mrt.reps").value == 2
