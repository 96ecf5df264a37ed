"""Dynamics scenarios: the shipped ones, their ceilings, bad scenario files, and --scenario on the CLI."""

from __future__ import annotations

import json

import pytest

from bots_engine.cli import main
from bots_engine.config import ConfigError, DynamicsConfig, StudyConfig
from bots_engine.environment.ceiling import ceiling
from bots_engine.environment.oracle import optimal_return
from bots_engine.sweeps.scenarios import list_scenarios, load_scenario

REQUIRED = {"default", "stochastic-uniform", "stochastic-beta", "fast-habituation", "slow-recovery",
            "high-disengagement", "weak-tailoring", "noisy-context", "short-episodes"}


def test_the_shipped_scenarios():
    names = list_scenarios()
    assert REQUIRED <= set(names) and names[0] == "default" and len(names) >= 8
    base = StudyConfig()
    for name in names:
        sc = load_scenario(name)
        assert sc.name == name and len(sc.description) > 40, name  # a one-line rationale in the file
        cfg = sc.apply(base)
        assert cfg.optimiser == base.optimiser and cfg.policy == base.policy  # only the dynamics (and L) change
        if name != "default":
            assert cfg.dynamics != base.dynamics or cfg.schedule.episode_length != base.schedule.episode_length
    assert load_scenario("noisy-context").apply(base).dynamics.observed_features == ("P", "H", "D")
    assert load_scenario("short-episodes").apply(base).schedule.episode_length == 20


@pytest.mark.parametrize("name", sorted(REQUIRED))
def test_every_scenario_has_a_ceiling_with_its_error(name):
    cfg = load_scenario(name).apply(StudyConfig())
    c = ceiling(cfg.dynamics, cfg.schedule.episode_length)
    assert c.value > 0
    if c.exact:
        assert c.se == 0 and c.value == optimal_return(cfg.dynamics, cfg.schedule.episode_length)
    else:
        assert 0 < c.se < 0.02 * c.value and "Monte Carlo lower bound" in c.method
    assert c == ceiling(cfg.dynamics, cfg.schedule.episode_length)  # seeded: the same estimate every time


def test_the_monte_carlo_bound_recovers_the_exact_optimum_where_both_apply():
    """A 'stochastic' variant without noise is the deterministic model: the estimate must equal the DP."""
    dyn = DynamicsConfig(variant="stochastic", stochastic_width=0.0, step_noise_sd=0.0)
    est = ceiling(dyn, 50)
    assert not est.exact
    assert est.value == pytest.approx(optimal_return(DynamicsConfig(), 50), rel=1e-9)


@pytest.mark.parametrize("text, message", [
    ('name = "x"\ndescription = "a scenario with a typo in it"\n[dynamics]\nhabituation_decy = 0.2\n', "unknown field"),
    ('name = "x"\ndescription = "a scenario out of range"\n[dynamics]\nhabituation_decay = 3.0\n', "less than or equal"),
    ('name = "x"\ndescription = "changes the budget"\n[schedule]\nmrt_size = 3\n', "episode_length"),
    ('name = "x"\n[dynamics]\nhabituation_decay = 0.2\n', "description"),
    ('name = "x"\ndescription = "extra table"\n[optimiser]\nmethod = "sobol"\n', "unknown key"),
    ("not = [toml", "not a valid TOML"),
])
def test_bad_scenario_files_name_the_problem(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as err:
        load_scenario(path)
    assert message in " ".join(err.value.problems)


def test_scenario_on_the_command_line(tiny_toml, tmp_path, capsys):
    assert main(["validate", str(tiny_toml), "--scenario", "fast-habituation"]) == 0
    assert "habituation_increment = 0.15" in capsys.readouterr().out
    assert main(["run", str(tiny_toml), "--scenario", "fast-habituation", "--reps", "1", "--out",
                 str(tmp_path / "fast")]) == 0
    assert main(["run", str(tiny_toml), "--reps", "1", "--out", str(tmp_path / "plain")]) == 0
    fast = json.loads((tmp_path / "fast" / "summary.json").read_text())
    plain = json.loads((tmp_path / "plain" / "summary.json").read_text())
    assert fast["study_average_return"]["mean"] < plain["study_average_return"]["mean"]  # habituation costs returns
    capsys.readouterr()
    assert main(["run", str(tiny_toml), "--scenario", "sunny-days", "--reps", "1"]) == 2
    err = capsys.readouterr().err
    assert "no such scenario" in err and "fast-habituation" in err
    assert main(["oracle", "--scenario", "noisy-context"]) == 0
    assert "Monte Carlo lower bound" in capsys.readouterr().out
