"""The ask/tell study, the round protocol, determinism, the summary and every method on a tiny config."""

from __future__ import annotations

import numpy as np
import pytest

from bots_engine.environment.oracle import optimal_return
from bots_engine.methods import METHOD_NAMES, get_method
from bots_engine.simulation import iterate_study, run_repetitions, run_study
from bots_engine.study.core import RoundOutcome, Study
from bots_engine.study.simulated import simulate_round
from bots_engine.study.summary import summarise

SUMMARY_KEYS = {"method", "space", "schedule", "reps", "study_average_return", "final_round_return",
                "recommended_return", "optimal_return", "wall_seconds"}


def _run_round(cfg, study: Study):
    prop = study.ask()
    traj = simulate_round(cfg, prop, study.repetition)
    study.tell(RoundOutcome.from_trajectory(traj))
    return prop, traj


def test_ask_is_idempotent_until_tell(tiny_config):
    study = Study(tiny_config)
    p0 = study.ask()
    assert study.ask() is p0
    assert p0.round_index == 0 and p0.phase == "mrt" and p0.size == 4 and p0.first_slot == 0
    np.testing.assert_allclose(p0.action_probabilities, 0.25)
    traj = simulate_round(tiny_config, p0, 0)
    study.tell(RoundOutcome.from_trajectory(traj))
    p1 = study.ask()
    assert p1 is not p0 and study.ask() is p1
    assert p1.round_index == 1 and p1.first_slot == 4
    np.testing.assert_array_equal(p1.slots, [4, 5, 6, 7])
    # a second Study with the same config proposes exactly the same Sobol batch
    other = Study(tiny_config)
    other.tell(RoundOutcome.from_trajectory(simulate_round(tiny_config, other.ask(), 0)))
    np.testing.assert_array_equal(other.ask().unit, p1.unit)


def test_tell_checks_its_input(tiny_config):
    study = Study(tiny_config)
    prop = study.ask()
    traj = simulate_round(tiny_config, prop, 0)
    f, a, r = traj.learning_data()
    with pytest.raises(ValueError, match="has 4 participants, got 3 returns"):
        study.tell(RoundOutcome(np.zeros(3), f, a, r))
    with pytest.raises(ValueError, match="finite"):
        study.tell(RoundOutcome(np.array([1.0, np.nan, 2.0, 3.0]), f, a, r))
    assert study.round_index == 0
    study.tell(RoundOutcome.from_trajectory(traj))
    assert study.round_index == 1


def test_phases_sizes_and_completion(tiny_config):
    study = Study(tiny_config)
    phases, sizes = [], []
    while not study.done:
        prop, _ = _run_round(tiny_config, study)
        phases.append(prop.phase)
        sizes.append(prop.size)
    assert phases == ["mrt", "sobol", "bo", "bo"]
    assert sizes == [4, 4, 3, 3]
    assert study.participants_used == 14
    assert study.X.shape == (10, 3) and study.Y.shape == (10,)
    assert ((study.X >= 0) & (study.X <= 1)).all()
    with pytest.raises(RuntimeError, match="complete"):
        study.ask()


def test_sobol_round_noise_sd_uses_proposed_sigmas(tiny_config):
    cfg = tiny_config.with_overrides(policy={"space": "beta+sigma_a"})
    study = Study(cfg)
    _run_round(cfg, study)
    prop = study.ask()
    assert prop.phase == "sobol"
    assert prop.values.shape == (4, 7) and prop.unit.shape == (4, 7)
    np.testing.assert_array_equal(prop.noise_sd, prop.values[:, 3:7])
    np.testing.assert_array_equal(prop.beta[:, 1:], prop.values[:, :3])
    np.testing.assert_array_equal(prop.beta[:, 0], 0.0)
    assert not np.any(prop.noise_sd == 25.0)
    assert ((prop.noise_sd >= 0.1) & (prop.noise_sd <= 50.0)).all()
    assert ((prop.beta[:, 1:] >= -100) & (prop.beta[:, 1:] <= 0)).all()
    # shared sigma: one value repeated over the four actions
    cfg2 = tiny_config.with_overrides(policy={"space": "beta+sigma"})
    s2 = Study(cfg2)
    _run_round(cfg2, s2)
    p2 = s2.ask()
    np.testing.assert_array_equal(p2.noise_sd, np.repeat(p2.values[:, 3:4], 4, axis=1))
    # beta only: the configured reward noise
    s3 = Study(tiny_config)
    _run_round(tiny_config, s3)
    np.testing.assert_array_equal(s3.ask().noise_sd, 25.0)


def test_turbo_state_after_sobol_round(tiny_config):
    study = Study(tiny_config)
    _run_round(tiny_config, study)
    assert study.trust_region is None
    _, traj = _run_round(tiny_config, study)  # Sobol round
    tr = study.trust_region
    assert tr is not None
    assert np.isfinite(tr.best_value) and tr.best_value == traj.returns.max()
    assert tr.length == 0.8 and tr.dim == 3 and tr.batch_size == 3
    assert tr.failure_tolerance == 2  # ceil(max(4/3, 3/3))
    prop = study.ask()  # first BO round runs inside the region
    assert prop.phase == "bo" and prop.trust_region is not None
    tv = prop.trust_region
    assert (prop.unit >= tv.lower_unit - 1e-9).all() and (prop.unit <= tv.upper_unit + 1e-9).all()
    np.testing.assert_array_equal(tv.center_unit, study.X[np.argmax(study.Y)])
    assert prop.gp is not None and prop.gp.train_x.shape == (4, 3)
    study.tell(RoundOutcome.from_trajectory(simulate_round(tiny_config, prop, 0)))
    assert study.trust_region.best_value == study.Y.max()


def test_first_bo_round_global_option(tiny_config):
    cfg = tiny_config.with_overrides(optimiser={"first_bo_round_global": True})
    study = Study(cfg)
    _run_round(cfg, study)
    _run_round(cfg, study)
    prop = study.ask()
    assert prop.round_index == 2 and prop.trust_region is None
    _run_round(cfg, study)
    assert study.ask().trust_region is not None


def test_workers_do_not_change_results(tiny_config):
    serial = run_repetitions(tiny_config, 2, workers=1)
    parallel = run_repetitions(tiny_config, 2, workers=2)
    assert [r.repetition for r in parallel] == [0, 1]
    for a, b in zip(serial, parallel):
        assert a.returns.shape == (14,)
        np.testing.assert_array_equal(a.returns, b.returns)
        assert a.recommended_return == b.recommended_return
        np.testing.assert_array_equal(a.recommendation.values, b.recommendation.values)
    assert not np.array_equal(serial[0].returns, serial[1].returns)  # repetitions differ


def test_seed_controls_results(tiny_config):
    a = run_study(tiny_config)
    b = run_study(tiny_config)
    c = run_study(tiny_config.with_overrides(seed=1))
    np.testing.assert_array_equal(a.returns, b.returns)
    assert not np.array_equal(a.returns, c.returns)


def test_summary_keys_and_study_average(tiny_config):
    results = run_repetitions(tiny_config, 2, workers=1)
    summary = summarise(tiny_config, results)
    s = summary.to_dict()
    assert SUMMARY_KEYS <= set(s)
    assert s["method"] == "turbo-qei" and s["space"] == "beta" and s["schedule"] == "R4B3" and s["reps"] == 2
    for metric in ("study_average_return", "final_round_return", "recommended_return"):
        assert set(s[metric]) == {"mean", "se", "n", "per_rep", "ci95"} and s[metric]["n"] == 2
    lo, hi = s["study_average_return"]["ci95"]
    half = 12.7062047 * s["study_average_return"]["se"]  # Student t(0.975, 1 degree of freedom)
    assert lo == pytest.approx(s["study_average_return"]["mean"] - half) and hi == pytest.approx(lo + 2 * half)
    assert type(summary).from_dict(s) == summary
    pooled = np.concatenate([r.returns for r in results])
    assert pooled.size == 28
    assert s["study_average_return"]["mean"] == pytest.approx(pooled.mean(), rel=1e-12)
    per_rep = [r.returns.mean() for r in results]
    np.testing.assert_allclose(s["study_average_return"]["per_rep"], per_rep, rtol=1e-12)
    assert s["study_average_return"]["se"] == pytest.approx(np.std(per_rep, ddof=1) / np.sqrt(2))
    assert s["final_round_return"]["mean"] == pytest.approx(np.mean([r.rounds[-1].returns.mean() for r in results]))
    assert s["recommended_return"]["mean"] == pytest.approx(np.mean([r.recommended_return for r in results]))
    assert s["optimal_return"] == pytest.approx(optimal_return(tiny_config.dynamics, 10))
    assert s["wall_seconds"] > 0
    assert len(s["per_round_mean_return"]) == 4
    assert sum(s["action_mix"]) == pytest.approx(1.0)
    m = results[0].metrics
    assert m["participants"] == 14
    assert m["post_mrt_average_return"] == pytest.approx(np.concatenate([r.returns for r in results[0].rounds[1:]]).mean())


def test_iterate_study_reports_progress(tiny_config):
    rounds = list(iterate_study(tiny_config))
    assert [r.round_index for r in rounds] == [0, 1, 2, 3]
    all_returns = np.concatenate([r.returns for r in rounds])
    assert rounds[-1].cumulative_mean_return == pytest.approx(all_returns.mean())
    assert rounds[0].best_value is None
    assert rounds[1].best_value == pytest.approx(rounds[1].returns.max())
    assert rounds[3].best_value == pytest.approx(np.concatenate([r.returns for r in rounds[1:]]).max())


@pytest.mark.parametrize("method", METHOD_NAMES)
def test_every_method_runs_on_tiny_config(tiny_config, method):
    cfg = tiny_config.with_overrides(optimiser={"method": method})
    res = run_study(cfg)
    phases = [r.phase for r in res.rounds]
    if get_method(method).family == "rl":
        assert phases == ["rl"] * 4  # every round, the MRT and Sobol rounds included, is an ordinary RL round
        assert res.recommendation is None and np.isfinite(res.recommended_return)
    elif method.startswith("ts-"):
        assert phases == ["mrt", "ts", "ts", "ts"]
        for r in res.rounds[1:]:
            np.testing.assert_array_equal(r.proposal.beta, 0.0)
        np.testing.assert_array_equal(res.recommendation.beta, 0.0)
    else:
        assert phases == ["mrt", "sobol", "bo", "bo"]
        for r in res.rounds[1:]:
            assert r.proposal.unit.shape == (r.proposal.size, 3)
            assert ((r.proposal.values >= -100) & (r.proposal.values <= 0)).all()
        assert res.recommendation.values.shape == (3,)
        has_region = [r.proposal.trust_region is not None for r in res.rounds]
        assert has_region == ([False, False, True, True] if get_method(method).trust_region else [False] * 4)
    assert res.returns.shape == (14,)
    assert np.isfinite(res.returns).all() and (res.returns >= 0).all()
    assert np.isfinite(res.recommended_return)
    assert res.metrics["study_average_return"] == pytest.approx(res.returns.mean())


def test_sobol_method_continues_the_sequence(tiny_config):
    cfg = tiny_config.with_overrides(optimiser={"method": "sobol"})
    res = run_study(cfg)
    units = np.concatenate([r.proposal.unit for r in res.rounds[1:]])
    assert units.shape == (10, 3)
    assert np.unique(units.round(12), axis=0).shape[0] == 10  # no point repeated


def _prior_equal(p, q):
    return np.array_equal(p.mean, q.mean) and np.array_equal(p.cov, q.cov)


@pytest.mark.parametrize("method", ["ts-fixed", "ts-update"])
def test_ts_prior_modes(tiny_config, method):
    cfg = tiny_config.with_overrides(optimiser={"method": method})
    study = Study(cfg)
    _run_round(cfg, study)  # MRT
    mrt_prior = study.mrt_prior
    assert mrt_prior is not None
    p1, _ = _run_round(cfg, study)  # round 1: TS(Update) has only the MRT data, so both equal the MRT prior
    np.testing.assert_allclose(p1.prior.mean, mrt_prior.mean, rtol=1e-10, atol=1e-10)
    p2 = study.ask()
    if method == "ts-fixed":
        assert _prior_equal(p2.prior, mrt_prior)
    else:
        assert not np.allclose(p2.prior.mean, mrt_prior.mean)
        # it is the regression on MRT + round 1 data
        from bots_engine.policy.thompson import fit_linear_prior

        ref = fit_linear_prior(study.data_features, study.data_actions, study.data_rewards, study.broad_prior(), 25.0)
        np.testing.assert_allclose(p2.prior.mean, ref.mean)


def test_mrt_prior_is_regression_on_mrt_data(tiny_config):
    from bots_engine.policy.thompson import fit_linear_prior

    study = Study(tiny_config)
    prop = study.ask()
    traj = simulate_round(tiny_config, prop, 0)
    study.tell(RoundOutcome.from_trajectory(traj))
    f, a, r = traj.learning_data()
    assert f.shape[1] == 4 and (f[:, 0] == 1).all()
    ref = fit_linear_prior(f, a, r, study.broad_prior(), 25.0)
    np.testing.assert_allclose(study.mrt_prior.mean, ref.mean)
    np.testing.assert_allclose(study.mrt_prior.cov, ref.cov)
    assert traj.learn.sum() == f.shape[0]


def test_state_dict_round_trip_resumes_identically(tiny_config):
    """A study paused after round 2, stored as JSON and resumed proposes exactly what an uninterrupted one does."""
    import json

    straight = Study(tiny_config)
    for _ in range(3):
        _run_round(tiny_config, straight)
    paused = Study(tiny_config)
    for _ in range(3):
        _run_round(tiny_config, paused)
    resumed = Study.from_state_dict(json.loads(json.dumps(paused.state_dict())))
    a, b = straight.ask(), resumed.ask()
    assert b.round_index == a.round_index == 3 and b.first_slot == a.first_slot
    np.testing.assert_array_equal(a.unit, b.unit)
    np.testing.assert_array_equal(a.prior.mean, b.prior.mean)
    assert resumed.trust_region == straight.trust_region
    _run_round(tiny_config, straight)
    _run_round(tiny_config, resumed)
    assert straight.done and resumed.done
    np.testing.assert_array_equal(straight.Y, resumed.Y)
