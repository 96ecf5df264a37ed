"""What ``bots run`` writes and the reports show (``export/tables.py``, ``export/report.py``), for a tiny run of two repetitions.

Every table is checked against the study results it was built from: one row per round, per
participant or per participant-day, with the same numbers; the files read back to the tables; the
study plan has the schedule's slots and dates and the proposals' parameters; the HTML report is
well-formed and its tables hold the numbers given to it.
"""

from __future__ import annotations

import json
import math
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import plotly.graph_objects as go
import pytest

from bots_engine.config import ACTION_NAMES, StudyConfig, feature_names
from bots_engine.export.report import Section, html_report
from bots_engine.export.tables import decisions_table, participants_table, rounds_table, study_plan, write_outputs
from bots_engine.optimisation.space import make_space
from bots_engine.provenance import engine_fingerprint
from bots_engine.simulation import run_study
from bots_engine.study.summary import summarise

TINY = {
    "name": "tiny-export", "seed": 11,
    "schedule": {"mrt_size": 4, "sobol_size": 4, "batch_sizes": [3, 2], "episode_length": 10, "days_between_rounds": 3,
                 "start_date": "2027-03-01"},
    "policy": {"space": "beta+sigma"},
    "dynamics": {"observed_features": ["C", "H", "D", "S"]},
    "optimiser": {"mc_samples": 32, "num_restarts": 2, "raw_samples": 32, "max_iterations": 20,
                  "recommendation_participants": 10},
}


@pytest.fixture(scope="module")
def run():
    """The tiny design and its two repetitions (one study each)."""
    cfg = StudyConfig.from_dict(TINY)
    return cfg, [run_study(cfg, rep) for rep in range(2)]


# ----------------------------------------------------------------------------- the CSV tables
def test_rounds_table_has_one_row_per_round_with_its_numbers(run):
    cfg, results = run
    table = rounds_table(results)
    assert len(table) == 2 * cfg.schedule.num_rounds
    assert list(table["rep"]) == [0] * 4 + [1] * 4 and list(table["round"]) == [0, 1, 2, 3] * 2
    assert list(table["phase"]) == ["mrt", "sobol", "bo", "bo"] * 2
    assert list(table["participants"]) == list(cfg.schedule.round_sizes) * 2
    for row, r in zip(table.itertuples(), [r for res in results for r in res.rounds]):
        assert row.mean_return == r.returns.mean() and row.sd_return == r.returns.std(ddof=0)
        assert row.disengagement_rate == r.trajectory.disengaged.mean()
        assert row.study_average_so_far == r.cumulative_mean_return
    # the study average so far is the mean over every participant of the rounds up to this one
    first = results[0]
    returns = np.concatenate([r.returns for r in first.rounds])
    assert table["study_average_so_far"].iloc[3] == pytest.approx(returns.mean())
    # the trust region and the GP appear in BO rounds only (TuRBO(qEI))
    assert table["trust_region_length"].iloc[:2].isna().all() and table["trust_region_length"].iloc[2:4].notna().all()
    assert table["gp_noise_variance"].iloc[2:4].notna().all()
    assert len(table["gp_lengthscales"].iloc[2].split()) == make_space(cfg.policy).dim


def test_participants_table_has_every_participant_with_their_return_and_actions(run):
    cfg, results = run
    table = participants_table(results)
    assert len(table) == 2 * cfg.schedule.total_participants
    mine = table[table["rep"] == 1]
    assert list(mine["participant"]) == list(range(cfg.schedule.total_participants))
    np.testing.assert_array_equal(mine["return"], np.concatenate([r.returns for r in results[1].rounds]))
    counts = mine[[f"n_{a}" for a in ACTION_NAMES]].to_numpy()
    np.testing.assert_array_equal(counts.sum(axis=1), mine["days_in_study"])  # one action per day in the study
    assert (mine["days_in_study"] <= cfg.schedule.episode_length).all()
    names = list(make_space(cfg.policy).names)
    assert names == ["beta_1", "beta_2", "beta_3", "sigma"]
    sobol = mine[mine["phase"] == "sobol"]
    np.testing.assert_array_equal(sobol[names].to_numpy(), results[1].rounds[1].proposal.values)
    assert mine[mine["phase"] == "mrt"][names].isna().all().all()  # the MRT randomises, it has no parameters


def test_decisions_table_rewards_sum_to_the_participants_returns(run):
    cfg, results = run
    table = decisions_table(results)
    assert list(table.columns[5:5 + 4]) == feature_names(cfg) == ["C", "H", "D", "S"]
    present = sum(int(r.trajectory.present.sum()) for res in results for r in res.rounds)
    assert len(table) == present
    totals = table.groupby(["rep", "participant"])["reward"].sum()
    people = participants_table(results).set_index(["rep", "participant"])["return"]
    np.testing.assert_allclose(totals.loc[people.index].to_numpy(), people.to_numpy(), rtol=0, atol=1e-9)
    assert set(table["action"]) <= {0, 1, 2, 3} and ((0 <= table["probability"]) & (table["probability"] <= 1)).all()
    # day 0 of every participant is the initial state: h = d = s = 0.1
    first_day = table[table["day"] == 0]
    assert (first_day[["H", "D", "S"]] == 0.1).all().all()
    # who disengaged has exactly one row marked so, the last
    gone = table[table["disengaged"] == 1]
    last = table.groupby(["rep", "participant"])["day"].max()
    assert all(last.loc[(r.rep, r.participant)] == r.day for r in gone.itertuples())


def test_write_outputs_files_read_back_to_the_tables(run, tmp_path):
    cfg, results = run
    summary = summarise(cfg, results)
    paths = write_outputs(cfg, results, summary, tmp_path / "out")
    assert sorted(p.name for p in paths) == ["config.toml", "decisions.csv", "participants.csv", "rounds.csv",
                                             "summary.json"]
    assert StudyConfig.from_toml(tmp_path / "out" / "config.toml") == cfg
    assert json.loads((tmp_path / "out" / "summary.json").read_text()) == json.loads(json.dumps(summary.to_dict()))
    rounds = pd.read_csv(tmp_path / "out" / "rounds.csv", float_precision="round_trip")
    np.testing.assert_array_equal(rounds["mean_return"], rounds_table(results)["mean_return"])  # exact
    people = pd.read_csv(tmp_path / "out" / "participants.csv", float_precision="round_trip")
    np.testing.assert_array_equal(people["return"], participants_table(results)["return"])
    decisions = pd.read_csv(tmp_path / "out" / "decisions.csv")
    np.testing.assert_allclose(decisions["reward"], decisions_table(results)["reward"], rtol=1e-5)  # 6 digits
    assert summary.study_average_return.values == tuple(r.metrics["study_average_return"] for r in results)


# ----------------------------------------------------------------------------- the study plan
def test_study_plan_has_every_slot_with_its_dates_and_parameters(run):
    cfg, results = run
    plan = study_plan(cfg, [r.proposal for r in results[0].rounds])
    assert list(plan["slot"]) == list(range(cfg.schedule.total_participants))
    assert list(plan["round"]) == [0] * 4 + [1] * 4 + [2] * 3 + [3] * 2
    # rounds follow each other: 10 days each, 3 days between
    assert plan.groupby("round")["cohort_start"].first().tolist() == ["2027-03-01", "2027-03-14", "2027-03-27",
                                                                      "2027-04-09"]
    assert plan.groupby("round")["cohort_end"].first().tolist() == ["2027-03-10", "2027-03-23", "2027-04-05",
                                                                    "2027-04-18"]
    names = list(make_space(cfg.policy).names)
    for r in results[0].rounds[1:]:
        np.testing.assert_array_equal(plan.loc[plan["round"] == r.round_index, names].to_numpy(), r.proposal.values)
    assert (plan.loc[plan["round"] == 0, "randomisation"] == "0.25 0.25 0.25 0.25").all()
    assert (plan.loc[plan["round"] > 0, "parameters"] == "simulated run (not protocol values)").all()
    blank = study_plan(cfg)  # before the study: the dates, no parameters yet
    assert blank[names].isna().all().all() and blank["cohort_start"].tolist() == plan["cohort_start"].tolist()
    assert (blank.loc[blank["round"] > 0, "parameters"] == "decided when the round comes").all()
    assert (blank.loc[blank["round"] == 0, "parameters"] == "none: the MRT randomises").all()


# ----------------------------------------------------------------------------- the HTML report
class _Strict(HTMLParser):
    """Checks that every element is closed in order, and collects the tables' cells and the headings."""

    VOID = {"meta", "br", "img", "hr", "input", "link"}

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.stack: list[str] = []
        self.tables: list[list[list[str]]] = []
        self.headings: list[str] = []
        self._cell: list[str] | None = None
        self._heading: list[str] | None = None

    def handle_starttag(self, tag, attrs):
        if tag not in self.VOID:
            self.stack.append(tag)
        if tag == "table":
            self.tables.append([])
        elif tag == "tr":
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self._cell = []
        elif tag == "h2":
            self._heading = []

    def handle_endtag(self, tag):
        assert self.stack and self.stack[-1] == tag, f"</{tag}> closes <{self.stack[-1] if self.stack else None}>"
        self.stack.pop()
        if tag in ("td", "th"):
            self.tables[-1][-1].append("".join(self._cell).strip())
            self._cell = None
        elif tag == "h2":
            self.headings.append("".join(self._heading))
            self._heading = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)
        if self._heading is not None:
            self._heading.append(data)


def test_the_report_is_well_formed_html_with_the_tables_numbers(run):
    cfg, results = run
    summary = summarise(cfg, results)
    table = pd.DataFrame(summary.table_rows(), columns=["metric", "value"])
    per_round = pd.DataFrame({"round": range(cfg.schedule.num_rounds), "mean return": summary.per_round_mean_return})
    figures = [go.Figure(go.Scatter(y=summary.per_round_mean_return)), go.Figure(go.Bar(y=summary.action_mix))]
    doc = html_report("Tiny <export> & report", [
        Section("Results & <design>", "First paragraph.\n\nSecond <b>not bold</b>.", tables=[table, per_round],
                figures=figures, code=cfg.to_toml()),
    ], subtitle="two repetitions")
    parser = _Strict()
    parser.feed(doc)
    parser.close()
    assert parser.stack == [], parser.stack  # everything opened was closed
    assert parser.headings == ["Results & <design>", "Versions"]
    assert "<title>Tiny &lt;export&gt; &amp; report</title>" in doc and "Second &lt;b&gt;not bold&lt;/b&gt;." in doc
    summary_cells, round_cells, versions_cells = parser.tables
    assert summary_cells[0] == ["metric", "value"]
    assert [tuple(r) for r in summary_cells[1:]] == summary.table_rows()  # every number, as the table formats it
    study_average = dict(summary.table_rows())["study-average return"]
    assert study_average == summary.study_average_return.format() and "±" in study_average
    for row, value in zip(round_cells[1:], summary.per_round_mean_return):
        assert math.isclose(float(row[1]), value, rel_tol=1e-5)
    assert ["engine_fingerprint", engine_fingerprint()] in versions_cells
    assert doc.count("plotly.js v") == 1 and doc.count('class="plotly-graph-div"') == 2  # plotly.js embedded once
    assert 'name = "tiny-export"' in doc  # the config, preformatted


def test_a_real_unit_is_shown_beside_the_model_units_and_changes_no_result():
    """dynamics.real_unit / real_per_model_unit: every return can be read in the designer's unit; the simulation,
    its cache key and the model-unit columns stay as they were."""
    from bots_engine.config import ConfigError, simulation_settings
    from bots_engine.export import charts
    from bots_engine.export.protocol import design_summary
    from bots_engine.export.tables import rounds_table
    from bots_engine.export.units import real_reading, unit_label
    from bots_engine.simulation import run_study
    from bots_engine.study.summary import summarise

    base = StudyConfig.from_toml(Path(__file__).resolve().parent.parent / "presets" / "tiny-demo.toml")
    cfg = base.with_overrides(dynamics={"real_unit": "steps", "real_per_model_unit": 2.5})
    assert simulation_settings(cfg) == simulation_settings(base)
    res, plain = run_study(cfg, 0), run_study(base, 0)
    assert res.metrics["study_average_return"] == plain.metrics["study_average_return"]
    table = rounds_table([res])
    assert table["mean_return_steps"].tolist() == pytest.approx((table["mean_return"] * 2.5).tolist())
    assert "mean_return_steps" not in rounds_table([plain]).columns
    assert unit_label(cfg.dynamics) == "model units (1 = 2.5 steps)" and unit_label(base.dynamics) == "model units"
    reading = real_reading(cfg.dynamics, 400.0, 10)
    assert reading == "≈ 1,000 steps per participant over the 10-day episode (100.0 a day)"
    words = design_summary(cfg, summarise(cfg, [res]))
    assert "one model unit is taken to be 2.5 steps" in words
    assert real_reading(cfg.dynamics, res.metrics["study_average_return"], 10) in words
    fig = charts.returns_by_round([0], [1.0], None, [1.0], ["mrt"], unit=unit_label(cfg.dynamics))
    assert "model units (1 = 2.5 steps)" in fig.layout.yaxis.title.text
    with pytest.raises(ConfigError, match="dynamics.real_unit"):
        base.with_overrides(dynamics={"real_unit": "<script>"})
