"""Design & simulate page under AppTest: the tiny study through the form, checked against the engine."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from app_testing import (
    chart_titled,
    charts,
    charts_of_every_tab,
    finish_jobs,
    fmt,
    load_tiny,
    metric,
    new_app,
    open_tab,
    patch_worker_step,
    restore_worker_step,
    texts,
    tiny_config,
    title,
    trace_names,
    wait_for_file,
    wait_until,
)

from app.form import FORM_TAB_KEY  # the form's tabs: only the open one is drawn
from bots_engine.config import ConfigError, StudyConfig
from bots_engine.export.verdict import format_probability
from bots_engine.simulation import iterate_study, run_repetitions, run_study
from bots_engine.study.results import study_metrics
from bots_engine.study.summary import summarise

RESULT_TABS = ["Returns", "GP posterior", "Trust region", "Proposed parameters", "Participants", "Distributions",
               "Repetitions"]  # the results' tabs (app/views/design.py): one is drawn at a time
RESULT_TABS_KEY = "design.results_tab"


def _run(at) -> None:
    at.button(key="btn.run").click().run()
    assert not at.exception, at.exception
    finish_jobs(at)


def _run_of(at):
    from app import jobs

    return jobs.get(at.session_state["run"], "design")


def test_tiny_study_matches_engine(monkeypatch, tmp_path):
    at = new_app(monkeypatch, tmp_path)
    load_tiny(at)
    assert "Loaded preset tiny-demo.toml." in texts(at.success)
    assert not at.button(key="btn.run").disabled
    _run(at)
    cfg = tiny_config()
    expected = run_study(cfg)
    assert any("Simulated study finished: rounds 0-3." == s for s in texts(at.success)), texts(at.success)
    assert metric(at, "Study-average return") == fmt(expected.metrics["study_average_return"])
    assert metric(at, "Final-round mean return") == fmt(expected.metrics["final_round_return"])
    assert metric(at, "Recommended-parameter return") == fmt(expected.recommended_return)
    assert metric(at, "Disengagement rate") == f"{expected.metrics['disengagement_rate']:.1%}"
    # every round as the engine runs it
    run = _run_of(at)
    assert run.config == cfg and run.status == "finished"
    for got, want in zip(run.rounds, iterate_study(cfg), strict=True):
        np.testing.assert_array_equal(got.returns, want.returns)
        np.testing.assert_array_equal(got.trajectory.actions, want.trajectory.actions)
    # returns (with the TS baselines and the ceiling), GP slices, contour, trust-region sizes, proposals, cohort, distributions:
    # one tab drawn at a time (the Returns tab first)
    assert [title(f) for f in charts(at)] == ["Mean return per round"]
    figs = charts_of_every_tab(at, RESULT_TABS_KEY, RESULT_TABS)
    assert len(figs) >= 7
    names = trace_names(chart_titled(at, "Mean return per round"))
    for name in ("mean return of the round", "study-average return so far", "TS(Fixed) study average",
                 "TS(Update) study average", "optimal ceiling"):
        assert name in names
    assert run.references["TS(Fixed) study average"] == pytest.approx(
        run_study(cfg.with_overrides(optimiser={"method": "ts-fixed"})).metrics["study_average_return"])
    titles = [title(f) for f in figs]
    for start in ("GP posterior mean ± 2 sd through the best point", "GP posterior mean over β₁ and β₂",
                  "TuRBO trust-region size by round", "Proposed parameter values by round", "Round 0: all 4 participants",
                  "Participant returns and disengagement by round"):
        assert any(t.startswith(start) for t in titles), (start, titles)
    assert not at.error
    # the GP that proposed round 3, with the trust region round 3 was drawn from, on the contour
    open_tab(at, RESULT_TABS_KEY, "GP posterior")
    at.select_slider(key="design.gp_round").set_value("round 3").run()
    assert not at.exception
    contour = trace_names(chart_titled(at, "GP posterior mean over β₁ and β₂ (round 3)"))
    assert {"trust region", "trust-region centre", "proposed in this round", "evaluated (colour = round)"} <= set(contour)
    # memory bounded: the finished run goes to disk (as the least recently read does); the page reads it back whole
    from app import jobs

    with jobs._LOCK:
        jobs._to_disk(run)
    assert jobs.get(run.id) is not run  # it was not in memory
    at.run()
    assert not at.exception, at.exception
    assert metric(at, "Study-average return") == fmt(expected.metrics["study_average_return"])
    assert at.session_state[RESULT_TABS_KEY] == "GP posterior"  # the open tab is kept, and what was chosen in it
    assert trace_names(chart_titled(at, "GP posterior mean over β₁ and β₂ (round 3)")) == contour  # the widgets too
    np.testing.assert_array_equal(_run_of(at).rounds[-1].returns, run.rounds[-1].returns)


@pytest.mark.parametrize("key, value, field, place", [
    ("cfg.schedule.mrt_size", 0, "schedule.mrt_size", "Schedule › MRT participants (round 0)"),
    ("cfg.schedule.shorthand", "R2B5", "schedule.batch_sizes", "Schedule › BO rounds"),
    ("cfg.policy.beta_bounds.0", 5.0, "policy.beta_bounds", "Method & parameters › Bounds of each β"),
])
def test_invalid_inputs_show_the_engine_message(monkeypatch, tmp_path, key, value, field, place):
    """The engine's message, with the field named by its tab and label in the form (not its config path)."""
    at = new_app(monkeypatch, tmp_path)
    open_tab(at, FORM_TAB_KEY, place.split(" › ")[0])  # the tab the message names: only the open one is drawn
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
        assert problem.startswith(field + ": ")
        assert problem.replace(field, place, 1) in shown, (problem, shown)
        assert "(got" not in problem or problem.count("got ") == 1  # the value is said once
    assert not any(p.startswith(field) for p in shown)
    assert at.button(key="btn.run").disabled


def test_stop_keeps_the_finished_rounds(monkeypatch, tmp_path):
    """Stop clicked while round 1 is in progress: the run stops after it, rounds 0 and 1 stay, labelled as such."""
    gate = tmp_path / "release"
    at = new_app(monkeypatch, tmp_path)
    load_tiny(at)
    patch_worker_step("wait", 1, gate)  # the worker holds round 1 until the test has clicked Stop
    try:
        at.button(key="btn.run").click().run()
        wait_for_file(Path(str(gate) + ".reached"))
        assert not at.button(key="btn.stop").disabled
        at.button(key="btn.stop").click().run()
        gate.touch()
        finish_jobs(at)
    finally:
        restore_worker_step()
    assert any("stopped after round 1 (2 of 4 rounds finished" in w for w in texts(at.warning)), texts(at.warning)
    rounds = list(iterate_study(tiny_config()))[:2]
    assert metric(at, "Study-average return") == fmt(study_metrics(rounds)["study_average_return"])
    assert metric(at, "Recommended-parameter return") == "n/a"
    assert len(charts_of_every_tab(at, RESULT_TABS_KEY, RESULT_TABS)) >= 3
    assert not at.button(key="btn.run").disabled and at.button(key="btn.stop").disabled
    # the rounds survive page switches
    at.switch_page("views/method.py").run()
    at.switch_page("views/design.py").run()
    assert not at.exception
    assert _run_of(at).rounds_done == 2
    assert metric(at, "Study-average return") == fmt(study_metrics(rounds)["study_average_return"])


def test_the_run_goes_on_across_page_switches_and_a_new_session_finds_it(monkeypatch, tmp_path):
    """The study runs on the server: clicks and page switches do not interrupt it, and a reload (a new session
    with the run's id in the URL) shows it where it is - read-only: only the session that started it may stop it."""
    from app_testing import MAIN, TIMEOUT
    from streamlit.testing.v1 import AppTest

    from app import jobs

    gate = tmp_path / "release"
    at = new_app(monkeypatch, tmp_path)
    load_tiny(at)
    patch_worker_step("wait", 2, gate)  # holds the run in round 2 until the test has looked
    try:
        at.button(key="btn.run").click().run()
        run_id = at.session_state["run"]
        wait_for_file(Path(str(gate) + ".reached"))
        wait_until(lambda: jobs.get(run_id).rounds_done == 2, "the server has rounds 0 and 1")
        for page in ("views/compare.py", "views/plan.py", "views/design.py"):
            at.switch_page(page).run()
            assert not at.exception
        assert at.query_params["run"] in (run_id, [run_id])
        assert any("running round 2: 2 of 4 rounds finished" in m.value for m in at.markdown), texts(at.markdown)
        fresh = AppTest.from_file(str(MAIN), default_timeout=TIMEOUT)  # the browser reloaded: a new session
        fresh.query_params["run"] = run_id
        fresh.run()
        assert not fresh.exception
        assert fresh.session_state["run"] == run_id
        assert any("running round 2" in m.value for m in fresh.markdown)
        assert fresh.button(key="btn.stop").disabled  # another session follows the run read-only
        assert any("read-only" in c for c in texts(fresh.caption)), texts(fresh.caption)
        assert not at.button(key="btn.stop").disabled
        gate.touch()
        finish_jobs(fresh)
    finally:
        restore_worker_step()
    assert jobs.get(run_id).status == "finished"
    expected = run_study(tiny_config())
    assert metric(fresh, "Study-average return") == fmt(expected.metrics["study_average_return"])
    # an id this server does not know (it was restarted) is said so, not ignored
    gone = AppTest.from_file(str(MAIN), default_timeout=TIMEOUT)
    gone.query_params["run"] = "feedfeedfeed"
    gone.run()
    assert any("no longer on this server" in w for w in texts(gone.warning))


def test_exception_in_a_round_is_one_readable_line(monkeypatch, tmp_path):
    at = new_app(monkeypatch, tmp_path)
    load_tiny(at)
    patch_worker_step("raise", 3)
    try:
        _run(at)
    finally:
        restore_worker_step()
    assert not at.exception
    errors = texts(at.error)
    assert any("failed in round 3: the GP fit did not converge" in e for e in errors), errors


def test_a_three_repetition_run_gives_the_verdict_against_ts_update(monkeypatch, tmp_path, downloads):
    """The verdict after a 3-repetition run: the paired gain over TS(Update) at the same repetitions, its 95% interval,
    the win share, P(gain > margin), the repetitions needed and the Monte Carlo warning - the engine's numbers."""
    from scipy import stats

    at = new_app(monkeypatch, tmp_path)
    load_tiny(at)
    at.number_input(key="cfg.repetitions").set_value(3).run()
    _run(at)
    cfg = tiny_config().with_overrides(repetitions=3)
    results = run_repetitions(cfg, 3, workers=1)
    s = summarise(cfg, results)
    want = f"{s.study_average_return.mean:,.1f} ± {s.study_average_return.se:,.1f}"
    open_tab(at, RESULT_TABS_KEY, "Repetitions")
    assert metric(at, "Study-average return (mean ± SE)") == want
    assert metric(at, "Study-average return (mean of 3 repetitions)") == want  # the headline tile: the mean, not rep 1
    assert _run_of(at).summary.study_average_return == s.study_average_return
    ts = [run_study(cfg.with_overrides(optimiser={"method": "ts-update"}), r).metrics["study_average_return"]
          for r in range(3)]
    diff = np.array([r.metrics["study_average_return"] for r in results]) - np.array(ts)
    se = diff.std(ddof=1) / np.sqrt(3)
    half = stats.t.ppf(0.975, 2) * se
    assert metric(at, "Paired gain over TS(Update)") == f"{diff.mean():+,.1f}"
    assert metric(at, "Repetitions won") == f"{np.mean(diff > 0):.0%} of 3"
    assert metric(at, "P(gain > 0)") == format_probability(stats.t.sf(-diff.mean() / se, 2))
    headline = [t for t in texts([*at.success, *at.warning, *at.error]) if "TS(Update): paired gain" in t]
    assert headline and f"{diff.mean() - half:+,.1f} to {diff.mean() + half:+,.1f}" in headline[0], headline
    from bots_engine.export.verdict import reps_for_half_width

    assert metric(at, f"Repetitions for ± {0.02 * np.mean(ts):,.1f}") == \
        f"{reps_for_half_width(diff.std(ddof=1), 0.02 * np.mean(ts)):,}"
    assert any(t.startswith("Monte Carlo error:") for t in texts(at.warning)) == (_run_of(at).verdict().warning()
                                                                                 is not None)
    # a margin the designer sets moves P(gain > margin)
    at.number_input(key="design.margin").set_value(50.0).run()
    assert metric(at, "P(gain > 50)") == format_probability(stats.t.sf((50 - diff.mean()) / se, 2))
    assert chart_titled(at, "The paired gain over TS(Update) as repetitions accumulate") is not None
    assert not at.exception
    # the protocol-ready summary states the numbers the page states
    words = downloads["tiny-demo-protocol.md"].decode("utf-8")
    assert f"Study-average return {want} (mean ± SE over 3 simulated studies, seed 0" in words
    assert f"paired gain {diff.mean():+,.1f} (95% interval {diff.mean() - half:+,.1f} to {diff.mean() + half:+,.1f})" \
        in words
    assert "## Schedule and calendar" in words and "first cohort starts on 2027-01-04" in words
    manifest = json.loads(downloads["tiny-demo-manifest.json"])
    assert manifest["repetitions"] == [0, 1, 2] and manifest["command"].startswith("bots run tiny-demo.toml --reps 3")
    assert StudyConfig.from_toml_text(manifest["config_toml"], "manifest") == cfg
    assert manifest["verdict"]["differences"] == pytest.approx(diff.tolist())
    assert "<h2>" in downloads["tiny-demo-protocol.html"].decode("utf-8")


@pytest.mark.parametrize("method, reason", [("reinforce", "Deep-RL baselines"), ("ts-update", "TS baselines")])
def test_baselines_run_without_gp_charts(monkeypatch, tmp_path, method, reason):
    at = new_app(monkeypatch, tmp_path)
    load_tiny(at)
    at.selectbox(key="cfg.optimiser.method").set_value(method).run()
    _run(at)
    expected = run_study(tiny_config().with_overrides(optimiser={"method": method}))
    assert metric(at, "Study-average return") == fmt(expected.metrics["study_average_return"])
    assert metric(at, "Recommended-parameter return") == fmt(expected.recommended_return)
    open_tab(at, RESULT_TABS_KEY, "GP posterior")  # it says why there is no GP
    assert any(reason in i for i in texts(at.info))


def test_schedule_table_editor(monkeypatch, tmp_path):
    at = new_app(monkeypatch, tmp_path)
    load_tiny(at)
    open_tab(at, FORM_TAB_KEY, "Schedule")  # only the open tab of the form is drawn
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
    # another tab of the form, then back: the edits are still in the table and in the design
    open_tab(at, FORM_TAB_KEY, "Dynamics")
    assert not at.data_editor and at.session_state["design_config"].schedule.batch_sizes == (3, 5, 2)
    open_tab(at, FORM_TAB_KEY, "Schedule")
    assert at.data_editor[0].value["participants"].tolist() == [3, 5, 2]
    assert at.session_state["design_config"].schedule.batch_sizes == (3, 5, 2)


def test_empty_table_row_is_reported_and_survives_a_page_switch(monkeypatch, tmp_path):
    at = new_app(monkeypatch, tmp_path)
    load_tiny(at)
    open_tab(at, FORM_TAB_KEY, "Schedule")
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
    assert at.session_state[FORM_TAB_KEY] == "Schedule"  # the form's open tab is kept too
    assert at.data_editor[0].value["participants"].isna().tolist() == [False, False, True]


def test_the_dashboard_opens_on_the_measured_best_design(monkeypatch, tmp_path):
    """presets/default.toml: budget-aware BOTS with the prior updated (docs/method.md section 7); the paper's
    settings stay in the Figure-1 presets."""
    at = new_app(monkeypatch, tmp_path)
    assert at.selectbox(key="cfg.optimiser.method").value == "bots-budget"
    assert at.selectbox(key="cfg.policy.prior_mode").value == "update"
    paper = StudyConfig.from_toml("presets/figure1-r14b10.toml")
    assert (paper.optimiser.method, paper.policy.prior_mode) == ("turbo-qei", "fixed")


def test_the_budget_aware_settings_are_in_the_form(monkeypatch, tmp_path):
    """Optimiser › Budget-aware BOTS: the explore power reaches the design, and a bad one is named as the form names it."""
    from app import state

    at = new_app(monkeypatch, tmp_path)
    open_tab(at, FORM_TAB_KEY, "Optimiser")
    at.number_input(key="cfg.optimiser.budget_aware.explore_power").set_value(2.0).run()
    assert not at.exception
    assert at.session_state[state.DESIGN_KEY].optimiser.budget_aware.explore_power == 2.0
    at.number_input(key="cfg.optimiser.budget_aware.explore_power").set_value(11.0).run()
    shown = " ".join(texts(at.error) + texts(at.warning) + texts(at.markdown))
    assert "Budget-aware BOTS" in shown and "Explore power" in shown and "10" in shown, shown


def test_the_class_ceiling_runs_in_the_background_with_progress_and_stop(monkeypatch, tmp_path):
    """The class ceiling is a background job: progress with the search's steps, Stop; once estimated it is measured on
    the mean over repetitions and drawn on the Returns chart."""
    from app_testing import wait_until

    from app import jobs
    from bots_engine.simulation.cache import cached_class_ceiling

    at = new_app(monkeypatch, tmp_path)
    at.number_input(key="cfg.repetitions").set_value(1).run()
    _run(at)  # the default design (R14B10, 50-day episodes): its ceiling search takes a minute or more
    at.button(key="btn.design.ceiling").click().run()
    job = jobs.get(at.session_state["ceiling"], "ceiling")
    assert job is not None and job.total == 12
    wait_until(lambda: job.done >= 1, "the first search step")
    at.run()
    assert not at.button(key="btn.design.ceiling_stop").disabled
    at.button(key="btn.design.ceiling_stop").click().run()
    job.join(180)
    at.run()
    assert job.status == "stopped", job.status
    assert "The class-ceiling search was stopped before it finished; nothing was cached." in texts(at.warning)

    # the tiny design's ceiling (seconds): the line uses the mean of the repetitions, and the chart draws the bound
    load_tiny(at)
    at.number_input(key="cfg.repetitions").set_value(2).run()
    _run(at)
    at.button(key="btn.design.ceiling").click().run()
    finish_jobs(at)
    cfg = tiny_config().with_overrides(repetitions=2)
    ceiling = cached_class_ceiling(cfg, compute=False)
    assert ceiling is not None
    bound = ceiling.study_bound(cfg.schedule)
    mean = _run_of(at).summary.study_average_return.mean
    lines = [t for t in texts(at.markdown) if "Class ceiling" in t]
    assert lines, [t for t in texts(at.markdown + at.caption + at.warning + at.error) if "eiling" in t]
    line = lines[0]
    assert f"this study reached {mean / bound:.0%} of that bound" in line
    assert "class-ceiling bound (study average)" in trace_names(chart_titled(at, "Mean return per round"))


def test_a_session_over_its_job_limit_gets_a_message_not_a_run(monkeypatch, tmp_path):
    from app import jobs

    at = new_app(monkeypatch, tmp_path)
    load_tiny(at)
    monkeypatch.setattr(jobs, "MAX_RUNNING_PER_SESSION", 0)
    at.button(key="btn.run").click().run()
    assert not at.exception
    assert any(w.startswith("Not started: 0 of your jobs are running") for w in texts(at.warning)), texts(at.warning)
    assert "run" not in at.session_state or at.session_state["run"] is None  # nothing followed
    assert not any(j.kind == "design" and j.running for j in jobs.all_jobs())
