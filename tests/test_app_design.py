"""Design & simulate page under AppTest: the tiny study through the form, checked against the engine."""

from __future__ import annotations

import numpy as np
import pytest
import streamlit as st
from app_testing import chart_titled, charts, fmt, load_tiny, metric, new_app, texts, tiny_config, title, trace_names

from bots_engine.config import ConfigError, StudyConfig
from bots_engine.simulation import SteppedStudy, iterate_study, run_repetitions, run_study
from bots_engine.study.results import study_metrics
from bots_engine.study.summary import summarise


def _run(at) -> None:
    at.button(key="btn.run").click().run()
    assert not at.exception, at.exception


def test_tiny_study_matches_engine(monkeypatch, tmp_path):
    at = new_app(monkeypatch, tmp_path)
    load_tiny(at)
    assert "Loaded preset tiny-demo.toml." in texts(at.success)
    assert not at.button(key="btn.run").disabled
    _run(at)
    cfg = tiny_config()
    expected = run_study(cfg)
    assert any("Simulated study finished: 4 rounds." == s for s in texts(at.success))
    assert metric(at, "Study-average return") == fmt(expected.metrics["study_average_return"])
    assert metric(at, "Final-round mean return") == fmt(expected.metrics["final_round_return"])
    assert metric(at, "Recommended-parameter return") == fmt(expected.recommended_return)
    assert metric(at, "Disengagement rate") == f"{expected.metrics['disengagement_rate']:.1%}"
    # every round as the engine runs it
    run = at.session_state["design_run"]
    assert run.config == cfg and run.status == "finished"
    for got, want in zip(run.rounds, iterate_study(cfg), strict=True):
        np.testing.assert_array_equal(got.returns, want.returns)
        np.testing.assert_array_equal(got.trajectory.actions, want.trajectory.actions)
    # returns (with the TS baselines and the ceiling), GP slices, contour, trust-region sizes, proposals, cohort, distributions
    figs = charts(at)
    assert len(figs) >= 7
    names = trace_names(chart_titled(at, "Mean return per round"))
    for name in ("mean return of the round", "study-average return so far", "TS(Fixed) study average",
                 "TS(Update) study average", "optimal ceiling"):
        assert name in names
    assert run.references["TS(Fixed) study average"] == pytest.approx(
        run_study(cfg.with_overrides(optimiser={"method": "ts-fixed"})).metrics["study_average_return"])
    titles = [title(f) for f in figs]
    for start in ("GP posterior mean ± 2 sd through the best point", "GP posterior mean over beta_1 and beta_2",
                  "TuRBO trust-region size by round", "Proposed parameter values by round", "Round 0: all 4 participants",
                  "Participant returns and disengagement by round"):
        assert any(t.startswith(start) for t in titles), (start, titles)
    assert not at.error
    # the GP that proposed round 3, with the trust region round 3 was drawn from, on the contour
    at.select_slider(key="design.gp_round").set_value("round 3").run()
    assert not at.exception
    contour = trace_names(chart_titled(at, "GP posterior mean over beta_1 and beta_2 (round 3)"))
    assert {"trust region", "trust-region centre", "proposed in this round", "evaluated (colour = round)"} <= set(contour)


@pytest.mark.parametrize("key, value, field", [
    ("cfg.schedule.mrt_size", 0, "schedule.mrt_size"),
    ("cfg.schedule.shorthand", "R2B5", "schedule.batch_sizes"),
    ("cfg.policy.beta_bounds.0", 5.0, "policy.beta_bounds"),
])
def test_invalid_inputs_show_the_engine_message(monkeypatch, tmp_path, key, value, field):
    at = new_app(monkeypatch, tmp_path)
    if key.startswith("cfg.schedule.shorthand"):
        at.text_input(key=key).set_value(value).run()
    else:
        at.number_input(key=key).set_value(value).run()
    assert not at.exception
    data = StudyConfig().to_dict()
    section, name = field.split(".")
    data[section][name] = {"cfg.schedule.mrt_size": 0, "cfg.schedule.shorthand": "R2B5",
                           "cfg.policy.beta_bounds.0": [5.0, 0.0]}[key]
    with pytest.raises(ConfigError) as exc:
        StudyConfig.from_dict(data)
    shown = texts(at.error)
    for problem in exc.value.problems:
        assert problem in shown, (problem, shown)
    assert any(p.startswith(field) for p in shown)
    assert at.button(key="btn.run").disabled


def test_stop_keeps_the_finished_rounds(monkeypatch, tmp_path):
    """A Stop click between rounds (its callback runs before the next round): the two rounds stay, labelled."""
    from app import state

    original = SteppedStudy.step

    def step_then_stop(self):
        res = original(self)
        if len(self.rounds) == 2:
            state.stop_run()  # what the Stop button's callback does
        return res

    monkeypatch.setattr(SteppedStudy, "step", step_then_stop)
    at = new_app(monkeypatch, tmp_path)
    load_tiny(at)
    _run(at)
    assert any("stopped after round 2" in w for w in texts(at.warning))
    rounds = list(iterate_study(tiny_config()))[:2]
    assert metric(at, "Study-average return") == fmt(study_metrics(rounds)["study_average_return"])
    assert metric(at, "Recommended-parameter return") == "n/a"
    assert len(charts(at)) >= 3
    assert not at.button(key="btn.run").disabled and at.button(key="btn.stop").disabled
    # the rounds survive page switches
    at.switch_page("views/method.py").run()
    at.switch_page("views/design.py").run()
    assert not at.exception
    assert at.session_state["design_run"].rounds_done == 2
    assert metric(at, "Study-average return") == fmt(study_metrics(rounds)["study_average_return"])


def test_interrupted_run_continues(monkeypatch, tmp_path):
    """Any click reruns the page mid-run; the run continues from the rounds it has, to the engine's result."""
    original = SteppedStudy.step
    interrupted = []

    def step_then_rerun(self):
        res = original(self)
        if len(self.rounds) == 1 and not interrupted:
            interrupted.append(True)
            st.rerun()  # as Streamlit does when the user clicks elsewhere during the run
        return res

    monkeypatch.setattr(SteppedStudy, "step", step_then_rerun)
    at = new_app(monkeypatch, tmp_path)
    load_tiny(at)
    _run(at)
    assert interrupted
    expected = run_study(tiny_config())
    assert metric(at, "Study-average return") == fmt(expected.metrics["study_average_return"])
    assert metric(at, "Recommended-parameter return") == fmt(expected.recommended_return)


def test_exception_in_a_round_is_one_readable_line(monkeypatch, tmp_path):
    original = SteppedStudy.step

    def failing_step(self):
        if len(self.rounds) == 3:
            raise ValueError("the GP fit did not converge")
        return original(self)

    monkeypatch.setattr(SteppedStudy, "step", failing_step)
    at = new_app(monkeypatch, tmp_path)
    load_tiny(at)
    _run(at)
    assert not at.exception
    errors = texts(at.error)
    assert any("failed in round 3: the GP fit did not converge" in e for e in errors), errors
    monkeypatch.setattr(SteppedStudy, "step", original)
    rounds = list(iterate_study(tiny_config()))[:3]
    assert metric(at, "Study-average return") == fmt(study_metrics(rounds)["study_average_return"])


def test_repetitions_summary_matches_engine(monkeypatch, tmp_path):
    at = new_app(monkeypatch, tmp_path)
    load_tiny(at)
    at.number_input(key="cfg.repetitions").set_value(2).run()
    _run(at)
    cfg = tiny_config().with_overrides(repetitions=2)
    s = summarise(cfg, run_repetitions(cfg, 2, workers=1))
    want = f"{s.study_average_return.mean:,.1f} ± {s.study_average_return.se:,.1f}"
    assert metric(at, "Study-average return (mean ± SE)") == want
    assert metric(at, "Study-average return (repetition 0)") == fmt(s.study_average_return.values[0])
    assert at.session_state["design_run"].summary.study_average_return == s.study_average_return


@pytest.mark.parametrize("method, reason", [("reinforce", "Deep-RL baselines"), ("ts-update", "TS baselines")])
def test_baselines_run_without_gp_charts(monkeypatch, tmp_path, method, reason):
    at = new_app(monkeypatch, tmp_path)
    load_tiny(at)
    at.selectbox(key="cfg.optimiser.method").set_value(method).run()
    _run(at)
    expected = run_study(tiny_config().with_overrides(optimiser={"method": method}))
    assert metric(at, "Study-average return") == fmt(expected.metrics["study_average_return"])
    assert metric(at, "Recommended-parameter return") == fmt(expected.recommended_return)
    assert any(reason in i for i in texts(at.info))


def test_schedule_table_editor(monkeypatch, tmp_path):
    at = new_app(monkeypatch, tmp_path)
    load_tiny(at)
    at.radio(key="cfg.schedule.mode").set_value("Round by round (table)").run()
    editor = at.data_editor[0]
    assert editor.value["participants"].tolist() == [3, 3]
    assert any("4 rounds (R4B3)" in s for s in texts(at.success))
    version = at.session_state["sched_version"]
    at.session_state[f"sched_editor_{version}"] = {"edited_rows": {1: {"participants": 5}}, "added_rows": [{"participants": 2}],
                                                   "deleted_rows": []}
    at.run()
    assert not at.exception
    assert at.session_state["design_config"].schedule.batch_sizes == (3, 5, 2)
    assert any("5 rounds (R5[3,5,2]), 18 participants" in s for s in texts(at.success)), texts(at.success)


def test_empty_table_row_is_reported_and_survives_a_page_switch(monkeypatch, tmp_path):
    at = new_app(monkeypatch, tmp_path)
    load_tiny(at)
    at.radio(key="cfg.schedule.mode").set_value("Round by round (table)").run()
    version = at.session_state["sched_version"]
    at.session_state[f"sched_editor_{version}"] = {"edited_rows": {}, "added_rows": [{}], "deleted_rows": []}
    at.run()
    assert not at.exception
    assert at.session_state["sched_rows"] == [3, 3, None]
    assert at.button(key="btn.run").disabled  # the empty round is a problem of the design, not a crash
    for page in ("views/method.py", "views/plan.py", "views/compare.py", "views/design.py"):
        at.switch_page(page).run()
        assert not at.exception, (page, at.exception)
    assert at.data_editor[0].value["participants"].isna().tolist() == [False, False, True]
