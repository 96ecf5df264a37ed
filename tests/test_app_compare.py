"""Compare page under AppTest: a cached comparison (tmp cache dir) and the toy-MDP tab, checked against the engine."""

from __future__ import annotations

import json

from app_testing import TINY_PRESET, chart_titled, new_app, table_with, texts, tiny_config, trace_names

from bots_engine.baselines.q_learning import QLearningConfig
from bots_engine.export.cache import cache_path
from bots_engine.simulation import run_repetitions
from bots_engine.simulation.toy_mdp_demo import ToyDemoSettings, toy_mdp_demo
from bots_engine.study.summary import summarise


def _table(at):
    return table_with(at, "study-average return")


def test_comparison_is_cached_on_disk(monkeypatch, tmp_path):
    at = new_app(monkeypatch, tmp_path, "views/compare.py")
    at.multiselect(key="cmp.presets").set_value([TINY_PRESET])
    at.multiselect(key="cmp.methods").set_value(["turbo-qei", "ts-fixed"])
    at.number_input(key="cmp.reps").set_value(2).run()
    assert any("2 combinations, 0 already in the cache" in c for c in texts(at.caption))
    at.button(key="btn.cmp_run").click().run()
    assert not at.exception and not at.error
    table = _table(at)
    assert table["source"].tolist() == ["computed", "computed"]
    cache = tmp_path / "cache"
    for k, method in enumerate(["turbo-qei", "ts-fixed"]):
        cfg = tiny_config().with_overrides(optimiser={"method": method}, repetitions=2)
        s = summarise(cfg, run_repetitions(cfg, 2, workers=1))
        mean, se = s.study_average_return.mean, s.study_average_return.se
        assert table["study-average return"][k] == f"{mean:,.1f} ± {se:,.1f}"
        stored = json.loads(cache_path(cfg, 2, cache).read_text())
        assert stored["summary"]["study_average_return"]["per_rep"] == list(s.study_average_return.values)
    assert len(list(cache.glob("*.json"))) == 2
    chart = chart_titled(at, "Study-average return by schedule")
    assert {"TuRBO(qEI)", "TS(Fixed)", "optimal ceiling"} <= set(trace_names(chart))

    # the second run reads both from the cache: same numbers, labelled
    mtimes = {p: p.stat().st_mtime_ns for p in cache.glob("*.json")}
    at.button(key="btn.cmp_run").click().run()
    assert not at.exception
    again = _table(at)
    assert again["source"].tolist() == ["cached", "cached"]
    assert again["study-average return"].tolist() == table["study-average return"].tolist()
    assert "2 results: 2 cached, 0 computed now." in texts(at.success)
    assert {p: p.stat().st_mtime_ns for p in cache.glob("*.json")} == mtimes


def test_comparison_inputs_are_checked(monkeypatch, tmp_path):
    at = new_app(monkeypatch, tmp_path, "views/compare.py")
    at.multiselect(key="cmp.methods").set_value([]).run()
    assert "choose at least one method" in texts(at.error)
    assert at.button(key="btn.cmp_run").disabled


def test_toy_mdp_tab_matches_engine(monkeypatch, tmp_path):
    at = new_app(monkeypatch, tmp_path, "views/compare.py")
    at.selectbox(key="toy.mdp").set_value(1)
    at.number_input(key="toy.episodes").set_value(6)
    at.number_input(key="toy.q_decay").set_value(0.1)  # the paper's rate, passed through to the engine
    at.number_input(key="toy.reps").set_value(1).run()
    at.button(key="btn.toy_run").click().run()
    assert not at.exception and not at.error
    settings = ToyDemoSettings(episodes=6, repetitions=1, seed=0, q_learning=QLearningConfig(epsilon_decay_rate=0.1))
    want = toy_mdp_demo(1, settings, workers=1).summary()
    assert want["methods"]["q_learning"] != toy_mdp_demo(1, ToyDemoSettings(episodes=6, repetitions=1, seed=0),
                                                         workers=1).summary()["methods"]["q_learning"]
    table = table_with(at, "score (mean ± SE)")
    assert table["method"].tolist() == ["TS", "BOTS", "Q-learning"]
    for k, name in enumerate(["ts", "bots", "q_learning"]):
        m = want["methods"][name]
        assert table["score (mean ± SE)"][k] == f"{m['mean']:,.1f} ± {m['se']:,.1f}"
    names = trace_names(chart_titled(at, "MDP 1: mean return per episode"))
    assert "optimal return" in names and "BOTS (policy learned so far)" in names and "Q-learning (episodes as run)" in names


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
