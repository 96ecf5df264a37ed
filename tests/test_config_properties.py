"""Property tests (Hypothesis): a config that validates runs, and anything else is a ConfigError naming the field.

The first property draws every number of the dynamics, the policy and the calendar anywhere inside
its validated range (extremes included) on a tiny schedule, runs the whole simulated study and the
study plan, and asks for finite returns and a finite recommendation. The second throws arbitrary
values at arbitrary fields: validation either accepts them or raises ConfigError - never anything
else.
"""

from __future__ import annotations

import datetime as dt
import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bots_engine.config import MAX_STEPS, ConfigError, StudyConfig
from bots_engine.export.tables import study_plan
from bots_engine.simulation.stepper import run_study

CHEAP = {"mc_samples": 16, "num_restarts": 1, "raw_samples": 16, "max_iterations": 5, "ts_candidates": 50,
         "recommendation_participants": 3}
METHODS = ["sobol", "turbo-qei", "turbo-ts", "bo-qei", "ts-fixed", "ts-update"]


def unit(lo: float = 0.0, hi: float = 1.0) -> st.SearchStrategy[float]:
    """Floats in [lo, hi] with the ends drawn often (where the crashes were)."""
    return st.one_of(st.sampled_from([lo, hi]), st.floats(lo, hi, allow_nan=False))


def positive(lo: float, hi: float) -> st.SearchStrategy[float]:
    """Log-uniform-ish floats in [lo, hi], ends included."""
    return st.one_of(st.sampled_from([lo, hi]),
                     st.floats(math.log10(lo), math.log10(hi)).map(lambda e: min(hi, max(lo, 10.0 ** e))))


@st.composite
def ordered_pair(draw, lo: float, hi: float, gap: float) -> tuple[float, float]:
    a = draw(unit(lo, hi - gap))
    b = draw(unit(a + gap, hi))
    return a, b


@st.composite
def configs(draw) -> dict:
    steps = unit(0.0, MAX_STEPS)
    features = draw(st.lists(st.sampled_from(["C", "P", "H", "D"]), min_size=1, max_size=4, unique=True))
    bo_rounds = draw(st.integers(1, 2))
    return {
        "name": "property",
        "seed": draw(st.integers(0, 2**63 - 1)),
        "dynamics": {
            "habituation_decay": draw(unit()), "habituation_increment": draw(unit()),
            "disengagement_decay": draw(unit()), "disengagement_increment": draw(unit()),
            "baseline_steps": [draw(steps), draw(steps)],
            "generic_reward": draw(steps), "tailored_reward": draw(steps), "wrong_tailored_reward": draw(steps),
            "disengagement_threshold": draw(unit(1e-6, 1.0)), "context_noise": draw(unit(0.0, 10.0)),
            "observed_features": features, "day_one_hot": draw(st.booleans()),
            "variant": draw(st.sampled_from(["deterministic", "stochastic"])),
            "stochastic_kind": draw(st.sampled_from(["uniform", "beta"])),
            "stochastic_width": draw(unit()), "stochastic_concentration": draw(positive(1e-3, 1e6)),
            "step_noise_sd": draw(steps),
        },
        "schedule": {
            "mrt_size": draw(st.integers(1, 4)), "sobol_size": draw(st.integers(1, 3)),
            "batch_sizes": draw(st.lists(st.integers(1, 3), min_size=bo_rounds, max_size=bo_rounds)),
            "episode_length": draw(st.integers(1, 8)), "days_between_rounds": draw(st.integers(0, 3650)),
            "start_date": draw(st.dates(dt.date(1990, 1, 1), dt.date(2100, 12, 31))).isoformat(),
        },
        "policy": {
            "space": draw(st.sampled_from(["beta", "beta+sigma", "beta+sigma_a"])),
            "beta_bounds": list(draw(ordered_pair(-1e6, 1e6, 1e-3))),
            "sigma_bounds": list(draw(ordered_pair(1e-3, 1e6, 1e-3))),
            "prior_mean": draw(unit(-1e6, 1e6)), "prior_variance": draw(positive(1e-6, 1e8)),
            "reward_noise_sd": draw(positive(1e-3, 1e6)),
            "prior_mode": draw(st.sampled_from(["fixed", "update"])),
            "probability_nodes": draw(st.sampled_from([8, 16])),
        },
        "optimiser": {"method": draw(st.sampled_from(METHODS)), **CHEAP},
    }


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
@given(configs())
def test_a_config_that_validates_runs(raw):
    cfg = StudyConfig.from_dict(raw)  # every value is inside its documented range: it must validate
    result = run_study(cfg)
    returns = result.returns
    assert returns.shape == (cfg.schedule.total_participants,) and np.isfinite(returns).all()
    assert math.isfinite(result.recommended_return)
    plan = study_plan(cfg)
    assert len(plan) == cfg.schedule.total_participants
    last = cfg.schedule.round_dates(cfg.schedule.num_rounds - 1)[1]
    assert last <= dt.date(9999, 12, 31)
    assert StudyConfig.from_toml_text(cfg.to_toml()) == cfg  # and it round-trips


FIELDS = ["seed", "repetitions", "name", "dynamics.generic_reward", "dynamics.baseline_steps",
          "dynamics.observed_features", "dynamics.disengagement_threshold", "schedule.batch_sizes",
          "schedule.mrt_size", "schedule.episode_length", "schedule.start_date", "schedule.budget",
          "policy.beta_bounds", "policy.sigma_bounds", "policy.reward_noise_sd", "policy.mrt_action_probabilities",
          "policy.space", "optimiser.method", "optimiser.mc_samples", "baselines.dqn.hidden_sizes",
          "baselines.dqn.buffer_size", "baselines.ppo.actor_hidden_sizes", "trust_region.length_min", "gp.lengthscale_prior"]
ANYTHING = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-(2**70), 2**70), st.floats(), st.text(max_size=12),
              st.sampled_from(["R4B3", "R0B0", "2027-13-01", "nan", "inf", "-0", "1e309", "R100000B100000"])),
    lambda inner: st.one_of(st.lists(inner, max_size=5), st.dictionaries(st.text(max_size=5), inner, max_size=3)),
    max_leaves=8)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.dictionaries(st.sampled_from(FIELDS), ANYTHING, min_size=1, max_size=4))
def test_any_value_in_any_field_is_accepted_or_a_config_error(overrides):
    raw: dict = {}
    for dotted, value in overrides.items():
        *sections, key = dotted.split(".")
        node = raw
        for s in sections:
            node = node.setdefault(s, {})
        node[key] = value
    try:
        cfg = StudyConfig.from_dict(raw)
    except ConfigError as exc:
        assert exc.problems and all(isinstance(p, str) and p for p in exc.problems)
        return
    # what validated is a config the engine can compute its sizes and calendar for
    assert cfg.schedule.total_participants >= 3
    cfg.schedule.round_dates(cfg.schedule.num_rounds - 1)
    assert StudyConfig.from_json(cfg.to_json()) == cfg
