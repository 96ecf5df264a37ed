"""Compare page under AppTest: a cached comparison (tmp cache dir) and the toy-MDP tab, checked against the engine."""

from __future__ import annotations

import io
import json
from html.parser import HTMLParser

import pandas as pd
import pytest
from app_testing import TINY_PRESET, chart_titled, finish_jobs, new_app, table_with, texts, tiny_config, trace_names

from bots_engine.baselines.q_learning import QLearningConfig
from bots_engine.simulation import run_repetitions
from bots_engine.simulation.cache import cache_key, cache_path
from bots_engine.simulation.toy_mdp_demo import ToyDemoSettings, toy_mdp_demo
from bots_engine.study.summary import summarise


def _table(at, reference: bool = False):
    """The results table; without the TS(Update) rows the page adds as the verdict's reference unless asked."""
    table = table_with(at, "study-average return")
    if reference:
        return table
    return table[~table["method"].str.endswith("(reference, added)")].reset_index(drop=True)


def test_comparison_is_cached_on_disk(monkeypatch, tmp_path):
    at = new_app(monkeypatch, tmp_path, "views/compare.py")
    at.multiselect(key="cmp.presets").set_value([TINY_PRESET])
    at.multiselect(key="cmp.methods").set_value(["turbo-qei", "ts-fixed"])
    at.multiselect(key="cmp.priors").set_value(["fixed"])
    at.number_input(key="cmp.reps").set_value(2).run()
    assert any("3 combinations × 2 repetitions: 0 already in the cache" in c for c in texts(at.caption)), \
        texts(at.caption)
    at.button(key="btn.cmp_run").click().run()
    finish_jobs(at)
    assert not at.error, texts(at.error)
    table = _table(at)
    assert table["source"].tolist() == ["computed", "computed"]  # (TS(Update), the added reference, too)
    cache = tmp_path / "cache"
    for k, method in enumerate(["turbo-qei", "ts-fixed"]):
        cfg = tiny_config().with_overrides(optimiser={"method": method}, repetitions=2)
        s = summarise(cfg, run_repetitions(cfg, 2, workers=1))
        # numbers, not text: the columns sort, and the CSV holds them exactly
        assert table["study-average return"][k] == s.study_average_return.mean
        assert table["SE"][k] == s.study_average_return.se
        assert (table["95% low"][k], table["95% high"][k]) == pytest.approx(s.study_average_return.ci95)
        stored = json.loads(cache_path(cfg, 2, cache).read_text())
        assert stored["summary"]["study_average_return"]["per_rep"] == list(s.study_average_return.values)
    assert len(list(cache.glob("*.json"))) == 3  # and TS(Update), the verdict's reference, added for the design
    # the paired verdict against TS(Update) at the same repetitions
    full = _table(at, reference=True)
    ref_cfg = tiny_config().with_overrides(optimiser={"method": "ts-update"}, repetitions=2)
    ref = summarise(ref_cfg, run_repetitions(ref_cfg, 2, workers=1)).study_average_return.values
    added = full[full["method"] == "TS(Update) (reference, added)"]
    assert len(added) == 1 and added["verdict"].iloc[0] == "reference"
    turbo = summarise(tiny_config().with_overrides(repetitions=2),
                      run_repetitions(tiny_config().with_overrides(repetitions=2), 2, workers=1))
    diffs = [a - b for a, b in zip(turbo.study_average_return.values, ref)]
    assert table["gain over TS(Update)"][0] == pytest.approx(sum(diffs) / 2)
    assert table["wins"][0] == pytest.approx(sum(d > 0 for d in diffs) / 2)
    assert table["verdict"][0] in ("beats TS(Update)", "worse than TS(Update)", "not distinguishable")
    assert any(t.startswith(f"tiny-demo with TuRBO(qEI) (fixed prior): {table['verdict'][0]} - paired gain") for t in
               texts(at.markdown))
    assert any("fewer than 3 repetitions" in w for w in texts(at.warning))
    assert {"space", "participants", "episode days", "study days"} <= set(table.columns)
    chart = chart_titled(at, "Study-average return by schedule")
    assert {"TuRBO(qEI)", "TS(Fixed)", "optimal ceiling"} <= set(trace_names(chart))

    # the second run reads both from the cache: same numbers, labelled
    mtimes = {p: p.stat().st_mtime_ns for p in cache.glob("*.json")}
    at.button(key="btn.cmp_run").click().run()
    finish_jobs(at)
    again = _table(at)
    assert again["source"].tolist() == ["cached", "cached"]
    assert again["study-average return"].tolist() == table["study-average return"].tolist()
    assert "3 results: 3 cached, 0 computed now." in texts(at.success)
    assert {p: p.stat().st_mtime_ns for p in cache.glob("*.json")} == mtimes


def test_designs_that_differ_only_in_name_share_the_cache(tmp_path):
    """The cache keys on what changes a result: name, calendar and budget check do not; any engine setting does."""
    cfg = tiny_config()
    renamed = cfg.with_overrides(name="figure1-copy", schedule={"start_date": "2031-05-05", "days_between_rounds": 7})
    assert cache_key(cfg, 3) == cache_key(renamed, 3)
    assert cache_key(cfg, 3) != cache_key(cfg.with_overrides(seed=cfg.seed + 1), 3)
    assert cache_key(cfg, 3) != cache_key(cfg.with_overrides(dynamics={"context_noise": 0.5}), 3)
    assert cache_key(cfg, 3) != cache_key(cfg, 4)


def test_the_engine_version_is_part_of_the_key(monkeypatch):
    from bots_engine.simulation import cache

    cfg = tiny_config()
    before = cache.cache_key(cfg, 2)
    monkeypatch.setattr(cache, "engine_fingerprint", lambda: "0.1.0+changed")
    assert cache.cache_key(cfg, 2) != before


def test_comparison_downloads_csv_and_html_report(monkeypatch, tmp_path, downloads):
    at = new_app(monkeypatch, tmp_path, "views/compare.py")
    at.multiselect(key="cmp.presets").set_value([TINY_PRESET])
    at.multiselect(key="cmp.methods").set_value(["ts-fixed", "ts-update"])
    at.number_input(key="cmp.reps").set_value(2).run()
    at.button(key="btn.cmp_run").click().run()
    finish_jobs(at)
    table = _table(at)
    csv = pd.read_csv(io.BytesIO(downloads["comparison.csv"]))
    assert csv["study-average return"].tolist() == pytest.approx(table["study-average return"].tolist())
    assert csv["method"].tolist() == ["TS(Fixed)", "TS(Update)"]
    html = downloads["comparison.html"].decode("utf-8")
    for share in table["disengagement"]:  # shares read as percentages in the report, as on the page
        assert f"<td>{share:.1%}</td>" in html

    class Check(HTMLParser):
        tags: list[str] = []
        sources: list[str] = []

        def handle_starttag(self, tag, attrs):
            self.tags.append(tag)
            self.sources += [v for k, v in attrs if k in ("src", "href") and v and "://" in v]

    parser = Check()
    parser.feed(html)
    assert {"html", "table", "script", "pre"} <= set(parser.tags)
    assert not parser.sources and len(html) > 1_000_000  # plotly.js is inside the file: it opens offline
    assert f"{table['study-average return'][0]:,.1f}" in html
    assert 'method = "ts-fixed"' in html  # the exact configs that reproduce the rows
    assert "Monte Carlo convergence of the paired gain" in html  # TS(Fixed) against TS(Update), 2 repetitions


def test_both_prior_modes_are_compared_by_default(monkeypatch, tmp_path):
    at = new_app(monkeypatch, tmp_path, "views/compare.py")
    assert at.multiselect(key="cmp.priors").value == ["fixed", "update"]
    at.multiselect(key="cmp.presets").set_value([TINY_PRESET])
    at.multiselect(key="cmp.methods").set_value(["turbo-qei", "ts-update"])
    at.number_input(key="cmp.reps").set_value(1).run()
    # TuRBO(qEI) under each prior mode; TS(Update) fixes its own prior mode and runs once
    assert any("3 combinations × 1 repetitions" in c for c in texts(at.caption)), texts(at.caption)
    at.button(key="btn.cmp_run").click().run()
    finish_jobs(at)
    table = _table(at)
    assert sorted(zip(table["method"], table["prior mode"])) == [("TS(Update)", "update"), ("TuRBO(qEI)", "fixed"),
                                                                 ("TuRBO(qEI)", "update")]
    names = set(trace_names(chart_titled(at, "Study-average return by schedule")))
    assert {"TuRBO(qEI), fixed prior", "TuRBO(qEI), update prior"} <= names
    at.multiselect(key="cmp.priors").set_value([]).run()
    assert "Prior modes: choose fixed, update or both" in texts(at.error)


def test_comparison_inputs_are_checked(monkeypatch, tmp_path):
    at = new_app(monkeypatch, tmp_path, "views/compare.py")
    at.multiselect(key="cmp.methods").set_value([]).run()
    assert "Methods: choose at least one method" in texts(at.error)
    assert at.button(key="btn.cmp_run").disabled


def test_toy_mdp_tab_matches_engine(monkeypatch, tmp_path):
    at = new_app(monkeypatch, tmp_path, "views/compare.py")
    at.selectbox(key="toy.mdp").set_value(1)
    at.number_input(key="toy.episodes").set_value(6)
    at.number_input(key="toy.q_decay").set_value(0.1)  # the paper's rate, passed through to the engine
    at.number_input(key="toy.reps").set_value(1).run()
    at.button(key="btn.toy_run").click().run()
    finish_jobs(at)
    assert not at.error
    settings = ToyDemoSettings(episodes=6, repetitions=1, seed=0, q_learning=QLearningConfig(epsilon_decay_rate=0.1))
    want = toy_mdp_demo(1, settings, workers=1).summary()
    assert want["methods"]["q_learning"] != toy_mdp_demo(1, ToyDemoSettings(episodes=6, repetitions=1, seed=0),
                                                         workers=1).summary()["methods"]["q_learning"]
    table = table_with(at, "score")
    assert table["method"].tolist() == ["TS", "BOTS", "Q-learning"]
    for k, name in enumerate(["ts", "bots", "q_learning"]):
        m = want["methods"][name]
        assert (table["score"][k], table["SE"][k]) == (m["mean"], m["se"])
        assert table["share of optimal"][k] == m["fraction_of_optimal"]
    names = trace_names(chart_titled(at, "MDP 1: mean return per episode"))
    assert "optimal return" in names and "BOTS (policy learned so far)" in names and "Q-learning (episodes as run)" in names
    # the caption says what the numbers say (no claim the table contradicts), and no internal names show
    caption = next(c for c in texts(at.caption) if c.startswith("Optimal return"))
    for name in ("ts", "bots", "q_learning"):
        fraction = want["methods"][name]["fraction_of_optimal"]
        label = {"ts": "TS", "bots": "BOTS", "q_learning": "Q-learning"}[name]
        expected = "reaches the optimum" if fraction >= 0.99 else f"({fraction:.0%} of it)"
        assert f"{label} " in caption and expected in caption
    assert "behaviour" not in " ".join(texts(at.caption) + list(table.columns))


def test_toy_mdp_progress_and_stop(monkeypatch, tmp_path):
    from app import jobs

    at = new_app(monkeypatch, tmp_path, "views/compare.py")
    at.number_input(key="toy.episodes").set_value(40)
    at.number_input(key="toy.reps").set_value(1).run()
    at.button(key="btn.toy_run").click().run()
    job = jobs.get(at.session_state["toy"], "toy")
    assert job.total == 40 and job.running
    assert not at.button(key="btn.toy_stop").disabled
    at.button(key="btn.toy_stop").click().run()
    finish_jobs(at)
    assert job.status in ("stopped", "finished")
    if job.status == "stopped":
        assert any("stopped after" in w for w in texts(at.warning))


def test_toy_mdp_invalid_settings_show_the_engine_message(monkeypatch, tmp_path):
    at = new_app(monkeypatch, tmp_path, "views/compare.py")
    at.number_input(key="toy.episodes").set_value(2).run()
    at.button(key="btn.toy_run").click().run()
    assert not at.exception
    assert "episodes: must be in 5..100000, got 2" in texts(at.error)
    at.number_input(key="toy.episodes").set_value(10)
    at.number_input(key="toy.q_decay").set_value(0.0).run()
    at.button(key="btn.toy_run").click().run()
    assert "q_epsilon_decay: must be in (0, 10], got 0.0" in texts(at.error)


def test_presets_that_differ_only_in_name_are_one_cached_result(monkeypatch, tmp_path):
    """default.toml and figure1-r14b10.toml are the same study under two names: computed once, the other a hit."""
    at = new_app(monkeypatch, tmp_path, "views/compare.py")
    at.multiselect(key="cmp.presets").set_value(["default.toml", "figure1-r14b10.toml"])
    at.multiselect(key="cmp.methods").set_value(["ts-fixed"])
    at.number_input(key="cmp.reps").set_value(1).run()
    at.button(key="btn.cmp_run").click().run()
    finish_jobs(at)
    table = _table(at)
    assert table["design"].tolist() == ["default", "figure1-r14b10"]
    assert table["source"].tolist() == ["computed", "cached"]
    assert table["study-average return"][0] == table["study-average return"][1]
    assert len(list((tmp_path / "cache").glob("*.json"))) == 2  # and TS(Update), the verdict's reference
