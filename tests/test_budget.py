"""The budget-aware BOTS method (bots-budget) and the class ceiling."""

from __future__ import annotations

import numpy as np
import pytest

from bots_engine.config import StudyConfig, TrustRegionConfig
from bots_engine.optimisation.space import make_space
from bots_engine.optimisation.strategies.budget import batch_split, explore_share, restart_allowed
from bots_engine.optimisation.strategy import BatchSplit
from bots_engine.optimisation.turbo import init_trust_region, update_trust_region
from bots_engine.simulation.cache import cached_class_ceiling, simulation_settings
from bots_engine.storage.codec import proposal_from_dict, proposal_to_dict
from bots_engine.study.class_ceiling import CeilingSettings, _evaluate, _first_rounds, class_ceiling
from bots_engine.study.core import Study
from bots_engine.study.simulated import simulated_rounds


def budget_config(tiny_config: StudyConfig, **budget) -> StudyConfig:
    return tiny_config.with_overrides(schedule={"batch_sizes": "R6B3"},
                                      optimiser={"method": "bots-budget", "budget_aware": budget})


# ----------------------------------------------------------------------------- the split
@pytest.mark.parametrize("sizes", [[60, 60], [10] * 12, [1] * 120, [5, 3, 9], [2] * 7])
@pytest.mark.parametrize("power", [0.0, 0.5, 1.0, 2.0])
def test_the_last_round_exploits_and_the_share_shrinks(sizes, power):
    splits = [batch_split(sizes, i, power) for i in range(len(sizes))]
    assert [s.size for s in splits] == sizes
    assert splits[-1].explore == 0 and splits[-1].exploit == sizes[-1]
    shares = [explore_share(s.remaining_share, power) for s in splits]
    assert all(a >= b for a, b in zip(shares, shares[1:]))  # never more exploration later
    total = sum(sizes)
    want = sum(b * explore_share((total - sum(sizes[: i + 1])) / total, power) for i, b in enumerate(sizes))
    assert abs(sum(s.explore for s in splits) - want) <= 1.0  # the cumulative allocation follows the schedule


def test_one_participant_rounds_alternate_as_the_schedule_says():
    splits = [batch_split([1] * 10, i, 1.0) for i in range(10)]
    explored = [s.explore for s in splits]
    assert explored[0] == 1 and explored[-1] == 0 and 3 <= sum(explored) <= 5  # ~ sum of (10-k-1)/10 = 4.5


def test_split_rejects_a_round_that_is_not_a_bo_round():
    with pytest.raises(ValueError, match="not one of"):
        batch_split([10, 10], 2, 1.0)


def test_no_restart_when_too_few_rounds_remain():
    assert restart_allowed(3, 3) and not restart_allowed(2, 3) and restart_allowed(0, 0)
    cfg = TrustRegionConfig()
    state = init_trust_region(3, 10, 100.0, cfg)
    state = state.__class__(**{**state.to_dict(), "length": cfg.length_min * 1.5, "failure_counter": 100})
    held = update_trust_region(state, np.array([0.0]), allow_restart=False)
    assert held.last_outcome == "hold" and held.length == cfg.length_min and held.restarts == 0
    restarted = update_trust_region(state, np.array([0.0]))
    assert restarted.last_outcome == "restart" and restarted.length == cfg.length_init


# ----------------------------------------------------------------------------- the method in a study
def test_bots_budget_is_deterministic_and_its_last_round_exploits(tiny_config):
    cfg = budget_config(tiny_config)
    runs = [list(simulated_rounds(Study(cfg))) for _ in range(2)]
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a.trajectory.returns, b.trajectory.returns)
        if a.proposal.unit is not None:
            np.testing.assert_array_equal(a.proposal.unit, b.proposal.unit)
    bo = [r.proposal for r in runs[0] if r.proposal.phase == "bo"]
    splits = [BatchSplit(**p.details["split"]) for p in bo]
    assert len(bo) == 4 and all(sp.size == p.size for sp, p in zip(splits, bo))
    last, first = bo[-1], bo[0]
    assert splits[-1].explore == 0 and splits[-1].exploit == last.size
    assert np.all(last.unit == last.unit[0])  # every last-round participant gets the GP-mean maximiser
    assert splits[0].explore >= 1  # with budget left the first BO round explores
    assert proposal_from_dict(proposal_to_dict(first)).details == first.details  # the store keeps the split


def test_bots_budget_never_restarts_with_too_few_rounds_left(tiny_config):
    cfg = budget_config(tiny_config, min_restart_rounds=1000).with_overrides(
        optimiser={"trust_region": {"length_init": 0.02, "length_min": 0.015, "improvement_threshold": 1.0}})
    outcomes = [r.proposal.trust_region.state.last_outcome for r in simulated_rounds(Study(cfg))
                if r.proposal.trust_region is not None]
    assert "restart" not in outcomes and "hold" in outcomes
    paper = cfg.with_overrides(optimiser={"method": "turbo-qei"})  # the paper's TuRBO restarts there
    outcomes = [r.proposal.trust_region.state.last_outcome for r in simulated_rounds(Study(paper))
                if r.proposal.trust_region is not None]
    assert "restart" in outcomes


def test_the_budget_settings_do_not_change_the_other_methods_cache_keys(tiny_config):
    a = tiny_config.with_overrides(optimiser={"budget_aware": {"explore_power": 3.0}})
    assert simulation_settings(a) == simulation_settings(tiny_config)
    b = budget_config(tiny_config, explore_power=2.0)  # the default is 3
    assert simulation_settings(b) != simulation_settings(budget_config(tiny_config))


def test_the_gp_noise_prior_is_the_budget_methods_only(tiny_config):
    assert Study(tiny_config).gp_noise_prior is None
    assert Study(budget_config(tiny_config)).gp_noise_prior == (1.1, 0.05)
    assert Study(budget_config(tiny_config, noise_prior=False)).gp_noise_prior is None


# ----------------------------------------------------------------------------- the class ceiling
SMALL = CeilingSettings(mrt_draws=1, search_points=48, search_participants=24, refine_points=3, children=4,
                        refine_steps=3, refine_participants=64, evaluation_participants=600)


def test_the_class_ceiling_is_within_its_error_of_a_brute_force_grid(tiny_config):
    cfg = tiny_config.with_overrides(schedule={"episode_length": 12})
    got = class_ceiling(cfg, SMALL)
    assert got.se > 0 and got.evaluations > 0 and set(got.values) == set(make_space(cfg.policy).names)
    # brute force: a 6 x 6 x 6 grid of beta, each point on 200 participants, the best on 600 fresh ones
    prior, _, _ = _first_rounds(cfg, 0)
    axis = (np.arange(6) + 0.5) / 6
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
    scores = _evaluate(cfg, prior, grid, 200, seed=12345).mean(axis=1)
    fresh = _evaluate(cfg, prior, grid[int(np.argmax(scores))][None], 600, seed=54321)[0]
    brute, brute_se = fresh.mean(), fresh.std(ddof=1) / np.sqrt(fresh.size)
    assert abs(got.value - brute) <= 3 * np.hypot(got.se, brute_se) + 0.02 * abs(brute), (got.value, brute)
    assert got.study_bound(cfg.schedule) < got.value  # the MRT and Sobol rounds cost something


def test_the_class_ceiling_is_cached_and_reproducible(tiny_config, tmp_path):
    quick = CeilingSettings(mrt_draws=1, search_points=8, search_participants=4, refine_points=2, children=2,
                            refine_steps=1, refine_participants=4, evaluation_participants=16)
    assert cached_class_ceiling(tiny_config, quick, tmp_path, compute=False) is None
    first = cached_class_ceiling(tiny_config, quick, tmp_path)
    assert len(list(tmp_path.glob("ceiling-*.json"))) == 1
    assert cached_class_ceiling(tiny_config, quick, tmp_path, compute=False) == first
    assert class_ceiling(tiny_config, quick) == first  # recomputed: the same numbers
    other_schedule = tiny_config.with_overrides(schedule={"batch_sizes": "R8B3"})  # the BO rounds do not matter
    assert cached_class_ceiling(other_schedule, quick, tmp_path, compute=False) == first
