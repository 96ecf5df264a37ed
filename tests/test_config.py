"""StudyConfig: defaults, TOML round trip, schedule shorthand and every validation path."""

from __future__ import annotations

import datetime as dt

import pytest
from pydantic import ValidationError

from bots_engine.config import ConfigError, StudyConfig, load_config, parse_schedule


def _problems(data: dict) -> list[str]:
    with pytest.raises(ConfigError) as info:
        StudyConfig.from_dict(data)
    assert info.value.problems, "ConfigError must carry at least one problem"
    assert str(info.value).startswith("invalid configuration:")
    return info.value.problems


def test_defaults_are_the_paper_scenario():
    cfg = StudyConfig()
    d = cfg.dynamics
    assert (d.habituation_decay, d.habituation_increment, d.disengagement_decay, d.disengagement_increment) == (
        0.1, 0.05, 0.1, 0.4)
    assert d.baseline_steps == (0.1, 0.1)
    assert (d.generic_reward, d.tailored_reward, d.wrong_tailored_reward) == (50.0, 200.0, 0.0)
    assert d.disengagement_threshold == 0.99 and d.context_noise == 0.1
    assert d.observed_features == ("C", "H", "D") and d.variant == "deterministic"
    s = cfg.schedule
    assert s.mrt_size == 10 and s.sobol_size == 10 and s.batch_sizes == (10,) * 12
    assert s.total_participants == 140 and s.num_rounds == 14 and s.label == "R14B10" and s.episode_length == 50
    p = cfg.policy
    assert p.space == "beta" and p.beta_bounds == (-100.0, 0.0) and p.sigma_bounds == (0.1, 50.0)
    assert p.prior_variance == 100.0 and p.reward_noise_sd == 25.0 and p.prior_mode == "fixed"
    o = cfg.optimiser
    assert o.method == "turbo-qei"
    assert o.trust_region.length_init == 0.8 and o.trust_region.length_min == 0.5**7 and o.trust_region.length_max == 1.6
    assert o.gp.lengthscale_prior == (3.0, 6.0) and o.gp.outputscale_prior == (2.0, 0.15) and o.gp.noise_init_sd == 0.7
    assert cfg.num_features == 4
    assert load_config(None) == cfg


def test_toml_round_trip(tmp_path):
    cfg = StudyConfig.from_dict({
        "name": "round trip", "seed": 17, "repetitions": 3,
        "dynamics": {"context_noise": 1.5, "observed_features": ["P", "H", "D", "T"], "day_one_hot": True,
                     "variant": "stochastic", "stochastic_kind": "beta", "baseline_steps": [0.2, 0.5]},
        "schedule": {"mrt_size": 6, "sobol_size": 8, "batch_sizes": [5, 3, 2], "days_between_rounds": 7,
                     "start_date": "2028-03-01", "budget": 24},
        "policy": {"space": "beta+sigma_a", "beta_bounds": [-50, 0], "prior_mode": "update",
                   "mrt_action_probabilities": [0.4, 0.2, 0.2, 0.2]},
        "optimiser": {"method": "turbo-ts", "trust_region": {"success_tolerance": 2}, "gp": {"noise_init_sd": 0.3}},
    })
    path = tmp_path / "cfg.toml"
    cfg.save_toml(path)
    again = StudyConfig.from_toml(path)
    assert again == cfg
    assert StudyConfig.from_json(cfg.to_json()) == cfg
    assert again.schedule.start_date == dt.date(2028, 3, 1)
    assert again.schedule.label == "R5[5,3,2]"
    assert again.num_features == 1 + 4 + 50
    # the default round-trips too
    path.write_text(StudyConfig().to_toml(), encoding="utf-8")
    assert StudyConfig.from_toml(path) == StudyConfig()


def test_schedule_shorthand():
    cfg = StudyConfig.from_dict({"schedule": {"batch_sizes": "R14B10"}})
    assert cfg.schedule.batch_sizes == (10,) * 12
    assert cfg.schedule.label == "R14B10"
    assert cfg.schedule.total_participants == 140
    assert parse_schedule("R122B1") == (1,) * 120
    assert parse_schedule(" r4 b60 ") == (60, 60)
    for label, batches in [("R4B60", 2), ("R8B20", 6), ("R26B5", 24), ("R32B4", 30), ("R62B2", 60)]:
        s = StudyConfig.from_dict({"schedule": {"batch_sizes": label}}).schedule
        assert s.label == label and len(s.batch_sizes) == batches and s.total_participants == 140


def test_with_overrides_revalidates():
    cfg = StudyConfig().with_overrides(optimiser={"method": "bo-qei"}, seed=5)
    assert cfg.optimiser.method == "bo-qei" and cfg.seed == 5
    assert cfg.optimiser.mc_samples == 128  # the rest of the section is kept
    with pytest.raises(ConfigError) as info:
        StudyConfig().with_overrides(schedule={"mrt_size": 0})
    assert any(p.startswith("schedule.mrt_size") for p in info.value.problems)


@pytest.mark.parametrize(
    "data,field,fragment",
    [
        ({"schedule": {"mrt_size": 0}}, "schedule.mrt_size", "greater than or equal to 1"),
        ({"schedule": {"sobol_size": -3}}, "schedule.sobol_size", "greater than or equal to 1"),
        ({"schedule": {"episode_length": -1}}, "schedule.episode_length", "greater than or equal to 1"),
        ({"schedule": {"batch_sizes": [10, 0, 10]}}, "schedule.batch_sizes", "in 1..100000"),
        ({"policy": {"beta_bounds": [0, -100]}}, "policy.beta_bounds", "lower bound must be below upper bound"),
        ({"policy": {"sigma_bounds": [-1, 5]}}, "policy.sigma_bounds", "in 0.001..1e6"),
        ({"dynamics": {"observed_features": ["C", "X"]}}, "dynamics.observed_features", "unknown feature name"),
        ({"dynamics": {"observed_features": ["C", "C"]}}, "dynamics.observed_features", "must not repeat"),
        ({"dynamics": {"context_noise": float("nan")}}, "dynamics.context_noise", "finite"),
        ({"dynamics": {"generic_reward": float("inf")}}, "dynamics.generic_reward", "finite"),
        ({"dynamics": {"baseline_steps": [0.1, -1.0]}}, "dynamics.baseline_steps", "in 0..100000"),
        ({"schedule": {"mrt_size": "ten"}}, "schedule.mrt_size", "valid integer"),
        ({"dynamics": {"variant": "chaotic"}}, "dynamics.variant", "deterministic"),
        ({"optimiser": {"method": "random"}}, "optimiser.method", "turbo-qei"),
        ({"schedule": {"mrt_sise": 10}}, "schedule.mrt_sise", "unknown field"),
        ({"colour": "blue"}, "colour", "unknown field"),
        ({"schedule": {"batch_sizes": "R2B10"}}, "schedule.batch_sizes", "R >= 3"),
        ({"schedule": {"batch_sizes": "foo"}}, "schedule.batch_sizes", "R14B10"),
        ({"policy": {"mrt_action_probabilities": [0.5, 0.5, 0.5, 0.5]}}, "policy.mrt_action_probabilities", "summing to 1"),
        ({"optimiser": {"trust_region": {"length_init": 2.0}}}, "optimiser.trust_region", "length_init <= length_max"),
        ({"optimiser": {"gp": {"lengthscale_prior": [0, 6]}}}, "optimiser.gp.lengthscale_prior", "in (0, 1e6]"),
    ],
)
def test_validation_errors_name_the_field(data, field, fragment):
    problems = _problems(data)
    assert len(problems) == 1, problems
    assert problems[0].startswith(field + ":"), problems
    assert fragment in problems[0], problems


def test_budget_mismatch():
    problems = _problems({"schedule": {"budget": 100}})
    assert len(problems) == 1
    p = problems[0]
    assert p.startswith("schedule") and "budget" in p
    assert "100" in p and "140" in p
    # a matching budget is fine
    assert StudyConfig.from_dict({"schedule": {"budget": 140}}).schedule.budget == 140


def test_value_given_is_reported():
    (p,) = _problems({"schedule": {"mrt_size": "ten"}})
    assert "'ten'" in p
    (p,) = _problems({"schedule": {"batch_sizes": "R2B10"}})
    assert "R2B10" in p


def test_multiple_problems_give_multiple_messages():
    problems = _problems({
        "schedule": {"mrt_size": 0, "episode_length": -1},
        "policy": {"beta_bounds": [0, -100]},
        "dynamics": {"context_noise": float("nan"), "observed_features": ["C", "X"]},
        "typo": 1,
    })
    assert len(problems) == 6
    for field in ("schedule.mrt_size", "schedule.episode_length", "policy.beta_bounds", "dynamics.context_noise",
                  "dynamics.observed_features", "typo"):
        assert sum(p.startswith(field + ":") for p in problems) == 1, (field, problems)


def test_file_errors(tmp_path):
    with pytest.raises(ConfigError) as info:
        StudyConfig.from_toml(tmp_path / "missing.toml")
    assert "does not exist" in info.value.problems[0]
    bad = tmp_path / "bad.toml"
    bad.write_text("this is = = not toml", encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        StudyConfig.from_toml(bad)
    assert "not valid TOML" in info.value.problems[0]
    with pytest.raises(ConfigError) as info:
        StudyConfig.from_json("{nope")
    assert "not valid JSON" in info.value.problems[0]


def test_config_is_frozen():
    cfg = StudyConfig()
    with pytest.raises(ValidationError):
        cfg.seed = 3  # type: ignore[misc]
    assert cfg.seed == 0
