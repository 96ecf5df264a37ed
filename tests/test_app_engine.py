"""The engine helpers the dashboard uses: GP rebuild from a snapshot, SteppedStudy, the summary cache, views."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from bots_engine.config import GPConfig
from bots_engine.export import views as V
from bots_engine.optimisation.gp import fit_gp, gp_from_snapshot, posterior_mean_sd, snapshot
from bots_engine.simulation import SteppedStudy, iterate_study, run_repetitions, run_study
from bots_engine.simulation import cache as C
from bots_engine.storage import create_study, next_round, simulate_round
from bots_engine.storage.codec import proposal_from_dict, proposal_to_dict
from bots_engine.study.summary import summarise


@pytest.fixture(scope="module")
def gp_data():
    rng = np.random.default_rng(7)
    X = rng.random((15, 3))
    Y = 1500 + 400 * np.sin(3 * X[:, 0]) - 200 * X[:, 1] ** 2 + rng.normal(0, 40, 15)
    model = fit_gp(X, Y, GPConfig())
    return X, Y, model, snapshot(model, X, Y), rng.random((200, 3))


def test_gp_from_snapshot_reproduces_the_fitted_posterior(gp_data):
    X, Y, model, snap, test_x = gp_data
    mean, sd = posterior_mean_sd(model, test_x)
    rebuilt = gp_from_snapshot(snap)
    m2, s2 = posterior_mean_sd(rebuilt, test_x)
    np.testing.assert_allclose(m2, mean, rtol=0, atol=1e-8 * np.abs(mean).max())
    np.testing.assert_allclose(s2, sd, rtol=1e-8, atol=1e-9)
    assert snap.mean_constant == pytest.approx(float(model.mean_module.constant.detach()))
    # no refit: the hyperparameters are exactly the snapshot's
    np.testing.assert_allclose(rebuilt.covar_module.base_kernel.lengthscale.detach().numpy().ravel(), snap.lengthscales)
    assert float(rebuilt.likelihood.noise.detach()) == pytest.approx(snap.noise_variance, rel=1e-12)


def test_gp_from_old_snapshot_uses_the_gls_mean(gp_data):
    X, Y, model, snap, test_x = gp_data
    old = dataclasses.replace(snap, mean_constant=None)
    assert "mean_constant" not in old.to_dict()
    mean, sd = posterior_mean_sd(model, test_x)
    m2, s2 = posterior_mean_sd(gp_from_snapshot(old), test_x)
    np.testing.assert_allclose(s2, sd, rtol=1e-8)
    assert np.abs(m2 - mean).max() < 1e-3 * Y.std()  # the fit's constant is (nearly) the GLS optimum


def test_snapshot_with_mean_constant_survives_the_store_codec(tiny_config):
    res = run_study(tiny_config)
    prop = res.rounds[-1].proposal
    assert prop.gp is not None and prop.gp.mean_constant is not None
    back = proposal_from_dict(json.loads(json.dumps(proposal_to_dict(prop))))
    assert back.gp.mean_constant == prop.gp.mean_constant
    old = proposal_to_dict(prop)
    del old["gp"]["mean_constant"]  # a store written before the field existed
    assert proposal_from_dict(old).gp.mean_constant is None


@pytest.mark.parametrize("method", ["turbo-qei", "sobol", "ts-update", "reinforce"])
def test_stepped_study_equals_run_study(tiny_config, method):
    cfg = tiny_config.with_overrides(optimiser={"method": method})
    want = run_study(cfg)
    run = SteppedStudy(cfg)
    with pytest.raises(RuntimeError):
        run.finish()
    while not run.done:
        run.step()
    with pytest.raises(RuntimeError):
        run.step()
    got = run.finish()
    assert run.finish() is got and run.result is got
    assert got.metrics == want.metrics
    assert got.recommended_return == want.recommended_return
    for a, b in zip(got.rounds, want.rounds, strict=True):
        np.testing.assert_array_equal(a.returns, b.returns)


def test_partial_result_and_final_gp(tiny_config):
    run = SteppedStudy(tiny_config)
    with pytest.raises(RuntimeError):
        run.partial_result()
    rounds = list(iterate_study(tiny_config))
    run.step(), run.step()
    part = run.partial_result()
    assert part.recommendation is None and np.isnan(part.recommended_return)
    assert part.metrics["study_average_return"] == pytest.approx(np.concatenate([r.returns for r in rounds[:2]]).mean())
    while not run.done:
        run.step()
    res = run.finish()
    gp = run.final_gp()
    # the final GP is the one the recommendation was read from
    center = V.best_point(gp)
    np.testing.assert_allclose(center, res.recommendation.unit)
    slices = V.posterior_slices(gp, V.space_of(tiny_config))
    assert slices[0]["center_mean"] == pytest.approx(res.recommendation.gp_mean, rel=1e-9)
    assert SteppedStudy(tiny_config.with_overrides(optimiser={"method": "ts-fixed"})).final_gp() is None


def test_posterior_views(tiny_config):
    res = run_study(tiny_config)
    snap = res.rounds[-1].proposal.gp
    space = V.space_of(tiny_config)
    slices = V.posterior_slices(snap, space, points=25)
    assert [s["name"] for s in slices] == list(space.names)
    for j, s in enumerate(slices):
        assert s["x"][0] == space.lower[j] and s["x"][-1] == space.upper[j] and len(s["mean"]) == 25
        assert np.all(s["sd"] >= 0)
    surf = V.posterior_surface(snap, space, 0, 2, points=12)
    assert surf["mean"].shape == (12, 12) and surf["names"] == ("beta_1", "beta_3")
    # a grid point on the surface equals the same point on the slice through the same centre
    center = V.best_point(snap)
    model = gp_from_snapshot(snap)
    x = center.copy()
    x[0], x[2] = 0.0, 1.0
    assert surf["mean"][-1, 0] == pytest.approx(posterior_mean_sd(model, x[None])[0][0])
    with pytest.raises(ValueError):
        V.posterior_surface(snap, space, 1, 1)


def test_round_views_and_store_views_agree(tiny_config, tmp_path):
    db = tmp_path / "s.db"
    create_study(tiny_config, db)
    for _ in range(tiny_config.schedule.num_rounds):
        next_round(db, tmp_path / "files")
        assert simulate_round(db).ok
    # the store reproduces iterate_study exactly (storage module docstring), so the views match
    cfg, stored = V.store_round_views(db)
    assert cfg == tiny_config
    simulated = V.round_views(list(iterate_study(tiny_config)))
    assert len(stored) == len(simulated) == 4
    for a, b in zip(stored, simulated):
        np.testing.assert_allclose(a.returns, b.returns)
        assert (a.values is None) == (b.values is None) and (a.gp is None) == (b.gp is None)
        assert (a.trust_region is None) == (b.trust_region is None)
    assert V.cumulative_average(stored) == pytest.approx(V.cumulative_average(simulated))
    vals, rnds, rets = V.evaluated_points(stored)
    assert vals.shape == (10, 3) and rnds.tolist() == [1] * 4 + [2] * 3 + [3] * 3
    rounds, best = V.best_so_far(stored)
    assert rounds == [1, 2, 3] and best.shape == (3, 3)
    k = int(np.argmax(rets))
    np.testing.assert_allclose(best[-1], vals[k])
    gp = V.store_final_gp(db)
    assert gp is not None and gp.train_x.shape == (10, 3)


def test_cached_summary(tiny_config, tmp_path, monkeypatch):
    monkeypatch.setenv(C.ENV_VAR, str(tmp_path / "env-cache"))
    assert C.default_cache_dir() == tmp_path / "env-cache"
    cfg = tiny_config.with_overrides(optimiser={"method": "ts-fixed"})
    want = summarise(cfg, run_repetitions(cfg, 2, workers=1))
    got = C.cached_summary(cfg, 2, workers=1)
    path = C.cache_path(cfg, 2)
    assert path.parent == tmp_path / "env-cache" and path.is_file()
    for k in ("study_average_return", "recommended_return", "per_round_mean_return", "optimal_return"):
        assert getattr(got, k) == getattr(want, k)
    # the second call reads the file and runs nothing
    monkeypatch.setattr("bots_engine.simulation.cache.run_repetitions",
                        lambda *a, **k: pytest.fail("recomputed a cached summary"))
    assert C.cached_summary(cfg, 2) == got
    # another number of repetitions or another config is another entry
    assert C.cache_key(cfg, 3) != C.cache_key(cfg, 2) != C.cache_key(cfg.with_overrides(seed=1), 2)
    assert C.load_cached_summary(cfg, 3) is None
    # an unreadable file is ignored (and recomputed)
    path.write_text("{ not json")
    assert C.load_cached_summary(cfg, 2) is None
    monkeypatch.undo()
    assert C.cached_summary(cfg, 2, tmp_path / "env-cache", workers=1).study_average_return == \
        want.study_average_return
    assert json.loads(path.read_text())["key"] == path.stem


def test_the_time_model_has_one_cost_per_step_of_a_design_run():
    """design_run_costs: one cost per round of repetition 0 and per further repetition (the ETA indexes it by the
    job's steps), summing to the studies it runs - this design's, its TS(Update) pairs and the two TS baselines."""
    from pathlib import Path

    from app import runs
    from bots_engine.config import StudyConfig

    for preset, reps in (("default.toml", 3), ("tiny-demo.toml", 1), ("figure1-r4b60.toml", 2)):
        cfg = StudyConfig.from_toml(Path(__file__).resolve().parent.parent / "presets" / preset).with_overrides(
            repetitions=reps)
        costs = runs.design_run_costs(cfg)
        assert len(costs) == cfg.schedule.num_rounds + reps - 1 == runs.DesignRun(config=cfg).total
        ts = [runs.study_seconds_model(cfg.with_overrides(optimiser={"method": m})) for m in ("ts-fixed", "ts-update")]
        assert sum(costs) == pytest.approx(reps * (runs.study_seconds_model(cfg) + ts[1]) + ts[0])
        assert len(runs.round_seconds_model(cfg)) == cfg.schedule.num_rounds
