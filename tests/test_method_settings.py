"""A method's own settings live beside its MethodSpec; what its strategy adds to a round is the strategy's.

Adding a method with settings of its own is its ``MethodSpec`` (with its ``MethodSettings`` class) in
``bots_engine/methods.py``, its strategy file and its test: the config, the result cache's key and the
dashboard's form read the registry. The subprocess test below adds such a method the way a contributor
would - one more entry in ``METHODS`` before the config is imported - and checks every place that
reads it.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bots_engine import methods
from bots_engine.config import ConfigError, OptimiserConfig, simulation_settings
from bots_engine.methods import METHODS, SETTINGS_SECTIONS, MethodSettings, MethodSpec, register_method
from bots_engine.optimisation.strategy import CORE_RECORD_KEYS, get_strategy
from bots_engine.simulation import iterate_study
from bots_engine.storage.codec import proposal_from_dict, proposal_to_dict

ROOT = Path(__file__).resolve().parent.parent


def test_every_settings_section_is_a_config_section_with_its_defaults():
    assert SETTINGS_SECTIONS == {"budget_aware": methods.BudgetAwareConfig}
    opt = OptimiserConfig()
    for key, model in SETTINGS_SECTIONS.items():
        assert opt.method_settings(key) == model()
        assert issubclass(model, MethodSettings) and model.title
    with pytest.raises(KeyError, match="no method settings section 'gp'"):
        opt.method_settings("gp")  # a section of every method is not a method's own


def test_a_methods_strategy_reads_the_section_its_spec_names():
    for spec in METHODS:
        if spec.fits_gp:
            assert get_strategy(spec.proposer).settings_key == spec.settings_key, spec.name


def test_a_settings_section_keys_results_only_of_the_methods_that_read_it(tiny_config):
    changed = tiny_config.with_overrides(optimiser={"budget_aware": {"explore_power": 1.0}})
    for spec in METHODS:
        a = simulation_settings(tiny_config.with_overrides(optimiser={"method": spec.name}))
        b = simulation_settings(changed.with_overrides(optimiser={"method": spec.name}))
        assert (a != b) == (spec.settings_key == "budget_aware"), spec.name
        assert ("budget_aware" in a["optimiser"]) == (spec.settings_key == "budget_aware")


def test_a_bad_setting_names_its_field_and_range(tiny_config):
    with pytest.raises(ConfigError) as err:
        tiny_config.with_overrides(optimiser={"budget_aware": {"explore_power": 11.0}})
    assert any(p.startswith("optimiser.budget_aware.explore_power") and "10" in p for p in err.value.problems)


def test_a_method_registered_at_run_time_cannot_add_a_section(monkeypatch):
    monkeypatch.setattr(methods, "_BY_NAME", dict(methods._BY_NAME))

    class Extra(MethodSettings):
        width: float = 1.0

    with pytest.raises(ValueError, match="can read a settings section of a built-in method"):
        register_method(MethodSpec("late", "bots", "Late", "a late method", proposer="qei",
                                   settings=Extra, settings_key="late"))
    # reading a built-in section is fine
    register_method(MethodSpec("late-budget", "bots", "Late", "a late method", proposer="budget", trust_region=True,
                               settings=methods.BudgetAwareConfig, settings_key="budget_aware"))


@pytest.mark.parametrize("method, key", [("bots-budget", "split"), ("bots-ucb", "ucb_weight")])
def test_what_a_strategy_adds_to_the_round_is_stored_and_explained(method, key, tiny_config):
    cfg = tiny_config.with_overrides(optimiser={"method": method})
    bo = [r.proposal for r in iterate_study(cfg) if r.phase == "bo"]
    strategy = get_strategy(methods.get_method(method).proposer)
    assert bo and all(key in p.details and not CORE_RECORD_KEYS & set(p.details) for p in bo)
    for p in bo:
        again = proposal_from_dict(json.loads(json.dumps(proposal_to_dict(p))))
        assert again.details == p.details  # the store keeps it
        assert strategy.explain(p.details)  # and the dashboard's trust-region table shows it
    assert strategy.explanation
    if method == "bots-ucb":
        weights = [p.details["ucb_weight"] for p in bo]
        assert weights == sorted(weights, reverse=True) and weights[-1] == 0.0  # the last round exploits
    plain = [r.proposal for r in iterate_study(tiny_config) if r.phase == "bo"]
    assert all(p.details == {} for p in plain)  # the paper's method records nothing of its own


ADD_A_METHOD = r'''
import json, sys
import numpy as np
from pydantic import Field
from bots_engine import methods
from bots_engine.methods import MethodSettings, MethodSpec


class SpreadConfig(MethodSettings):
    """Toy settings: how far each participant is pushed from the best point."""

    title = "Spread"
    width: float = Field(0.1, ge=0.0, le=1.0, description="half-width of the spread, on the unit cube")


spec = MethodSpec("toy-spread", "bots", "Spread", "participants spread around the best point", proposer="toy_spread",
                  trust_region=True, paper=False, settings=SpreadConfig, settings_key="spread")
methods.METHODS += (spec,)  # one more entry in the registry, before anything reads it
methods._BY_NAME[spec.name] = spec
methods.METHOD_NAMES += (spec.name,)
methods.SETTINGS_SECTIONS = methods._sections(methods.METHODS)

from bots_engine.config import ConfigError, StudyConfig, simulation_settings
from bots_engine.optimisation.strategy import BOStrategy, register_strategy
from bots_engine.simulation import iterate_study


class Spread(BOStrategy):
    key = "toy_spread"
    settings_key = "spread"

    def details(self, ctx, split):
        return {"spread_width": self.settings(ctx.optimiser).width}

    def propose(self, ctx, lower, upper, center, incumbent, split):
        rng = np.random.default_rng(ctx.seed)
        w = self.settings(ctx.optimiser).width
        best = ctx.X[int(np.argmax(ctx.Y))]
        return np.clip(best + rng.uniform(-w, w, (ctx.size, best.size)), lower, upper)


register_strategy(Spread())
cfg = StudyConfig.from_dict(json.loads(sys.argv[1])).with_overrides(optimiser={"method": "toy-spread",
                                                                                  "spread": {"width": 0.05}})
out = {"default": StudyConfig().optimiser.spread.width, "width": cfg.optimiser.spread.width,
       "keyed": "spread" in simulation_settings(cfg)["optimiser"],
       "keyed_for_others": "spread" in simulation_settings(cfg.with_overrides(optimiser={"method": "turbo-qei"}))["optimiser"]}
try:
    cfg.with_overrides(optimiser={"spread": {"width": 2.0}})
except ConfigError as e:
    out["error"] = e.problems
out["details"] = [r.proposal.details for r in iterate_study(cfg) if r.phase == "bo"]
out["roundtrip"] = StudyConfig.from_dict(cfg.to_dict()).optimiser.spread.width
print(json.dumps(out))
'''


def test_adding_a_method_with_settings_is_its_spec_its_strategy_and_its_test(tiny_config):
    done = subprocess.run([sys.executable, "-c", ADD_A_METHOD, json.dumps(tiny_config.to_dict())], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["default"] == 0.1 and out["width"] == 0.05 and out["roundtrip"] == 0.05
    assert out["keyed"] and not out["keyed_for_others"]
    assert any(p.startswith("optimiser.spread.width") for p in out["error"])
    assert out["details"] == [{"spread_width": 0.05}] * 2



def _trust_region_table(method: str, config_json: str) -> None:  # runs inside AppTest's script
    from app import panels
    from bots_engine.config import StudyConfig  # AppTest runs this function's source on its own
    from bots_engine.export.views import round_views
    from bots_engine.simulation import iterate_study

    cfg = StudyConfig.model_validate_json(config_json).with_overrides(optimiser={"method": method})
    panels.trust_region_section(cfg, round_views(list(iterate_study(cfg))), "t")


@pytest.mark.parametrize("method, column", [("bots-budget", "explore"), ("bots-ucb", "UCB weight"),
                                            ("turbo-qei", None)])
def test_the_trust_region_table_shows_what_the_strategy_added(method, column, tiny_config):
    from streamlit.testing.v1 import AppTest

    at = AppTest.from_function(_trust_region_table, args=(method, tiny_config.model_dump_json()),
                               default_timeout=120).run()
    assert not at.exception, at.exception
    columns = list(at.dataframe[0].value.columns)
    captions = " ".join(c.value for c in at.caption)
    strategy = get_strategy(methods.get_method(method).proposer)
    if column is None:
        assert "exploit" not in columns and "UCB weight" not in columns and not strategy.explanation
    else:
        assert column in columns and strategy.explanation in captions
