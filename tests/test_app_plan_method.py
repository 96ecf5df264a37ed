"""Study plan and Method pages under AppTest: the calendar, the two-year warning, the downloads, the equations."""

from __future__ import annotations

import io

import pandas as pd
import pytest
from app_testing import chart_titled, load_tiny, metric, new_app, open_tab, run_design, table_with, texts, tiny_config

from app.form import FORM_TAB_KEY
from bots_engine.config import StudyConfig
from bots_engine.export.tables import decisions_table, rounds_table, study_plan
from bots_engine.simulation import run_study


def test_plan_of_the_default_design_warns_beyond_two_years(monkeypatch, tmp_path):
    at = new_app(monkeypatch, tmp_path, "views/plan.py")
    cfg = StudyConfig.from_toml("presets/default.toml")
    assert metric(at, "Total duration") == f"{cfg.schedule.duration_days:,} days" == "700 days"
    # 14 rounds of 50 days: 700 days, under two years; but no days between rounds to analyse one
    assert [w.split(":")[0] for w in texts(at.warning)] == ["No days between rounds (days_between_rounds = 0)"]
    at.switch_page("views/design.py").run()
    open_tab(at, FORM_TAB_KEY, "Schedule")  # only the form's open tab is drawn
    at.text_input(key="cfg.schedule.shorthand").set_value("R26B5").run()
    at.switch_page("views/plan.py").run()
    assert not at.exception
    assert metric(at, "Total duration") == "1,300 days"
    assert any("more than two years" in w for w in texts(at.warning))
    calendar = table_with(at, "participants")
    assert len(calendar) == 26 and calendar["participants"].sum() == 140


def test_plan_downloads_after_a_tiny_run(monkeypatch, tmp_path, downloads):
    at = new_app(monkeypatch, tmp_path)
    load_tiny(at)
    run_design(at)
    at.switch_page("views/plan.py").run()
    assert not at.exception and not at.error
    cfg = tiny_config()
    assert metric(at, "Total duration") == f"{cfg.schedule.duration_days} days"
    assert chart_titled(at, "Study timeline")
    keys = {b.key for b in at.download_button}
    assert keys == {"dl.plan.plan", "dl.plan.config", "dl.plan.rounds", "dl.plan.participants", "dl.plan.decisions"}
    # the TOML is what `bots run` reads back as the same config
    toml_path = tmp_path / "downloaded.toml"
    toml_path.write_bytes(downloads["tiny-demo.toml"])
    assert StudyConfig.from_toml(toml_path) == cfg
    # by default the plan leaves the later rounds' parameters to their rounds, and says so
    res = run_study(cfg)
    plan = pd.read_csv(io.BytesIO(downloads["tiny-demo-plan.csv"]))
    pd.testing.assert_frame_equal(plan, pd.read_csv(io.StringIO(study_plan(cfg).to_csv(index=False))))
    assert plan["beta_1"].isna().all() and (plan.loc[plan["round"] > 0, "parameters"] == "decided when the round "
                                                                                        "comes").all()
    assert any("days_between_rounds = 0" in w for w in texts(at.warning))  # the tiny demo has no gap
    # asked for, it carries the simulated run's values, labelled as simulated
    at.checkbox(key="chk.plan.simulated").check().run()
    plan = pd.read_csv(io.BytesIO(downloads["tiny-demo-plan.csv"]))
    want = study_plan(cfg, [r.proposal for r in res.rounds])
    pd.testing.assert_frame_equal(plan, pd.read_csv(io.StringIO(want.to_csv(index=False))))
    assert plan["beta_1"].notna().sum() == 10  # Sobol and BO slots
    assert (plan.loc[plan["round"] > 0, "parameters"] == "simulated run (not protocol values)").all()
    rounds = pd.read_csv(io.BytesIO(downloads["tiny-demo-rounds.csv"]))
    assert rounds["mean_return"].tolist() == pytest.approx(rounds_table([res])["mean_return"].tolist())
    decisions = pd.read_csv(io.BytesIO(downloads["tiny-demo-decisions.csv"]))
    assert len(decisions) == len(decisions_table([res]))


def test_method_page(monkeypatch, tmp_path):
    at = new_app(monkeypatch, tmp_path, "views/method.py")
    assert not at.exception
    assert len(at.latex) >= 8
    headers = texts(at.header)
    for h in ("2. Extended Thompson sampling (xTS)", "3. Priors from a micro-randomised trial",
              "4. BOTS: batch Bayesian optimisation of the xTS parameters"):
        assert h in headers
    assert any("TuRBO" in s for s in texts(at.subheader))
