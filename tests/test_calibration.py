"""Fitting the JITAI dynamics to a decision log: recovery, latent states never read, bad input, outputs.

The statistical properties over many logs (bias, error, coverage, false alarms, detection) are
measured by ``benchmarks/fit_recovery.py``; these tests hold the behaviour on small fixed cases.
"""

from __future__ import annotations

import csv
import io
import json
import tomllib
from dataclasses import replace

import numpy as np
import pytest
from storage_testing import mrt_study

from bots_engine.calibration.checks import posterior_predictive, verdict
from bots_engine.calibration.data import LogInputError, panel_from_store, read_log
from bots_engine.calibration.fit import fit_log
from bots_engine.calibration.model import BY_NAME, PARAMETERS, habituation_after, habituation_mean_after, replay
from bots_engine.calibration.synthetic import simulate_mrt
from bots_engine.cli import main
from bots_engine.config import DynamicsConfig, StudyConfig
from bots_engine.environment import dynamics as dyn
from bots_engine.sweeps.scenarios import load_scenario

STOCHASTIC = load_scenario("stochastic-uniform").apply(StudyConfig())
DETERMINISTIC = StudyConfig()


@pytest.fixture(scope="module")
def stochastic_log():
    return simulate_mrt(STOCHASTIC.dynamics, 40, 50, seed=11)


@pytest.fixture(scope="module")
def stochastic_fit(stochastic_log):
    return fit_log(stochastic_log.panel, STOCHASTIC.dynamics, seed=0)


def _estimates(fit) -> dict[str, tuple]:
    return {n: (e.estimate, e.lo95, e.hi95, e.identified) for n, e in fit.estimates.items()}


def test_the_latent_habituation_is_the_simulators(stochastic_log):
    """In a deterministic world the reconstructed h' equals the simulator's, day by day."""
    sim = simulate_mrt(DETERMINISTIC.dynamics, 10, 30, seed=2)
    h = habituation_after(sim.panel.action, np.array([0.1]), np.array([0.05]))[0]
    h_before = sim.latent["H"]
    logged = sim.panel.logged
    # the simulator's H of day t+1 is h' of day t
    both = logged[:, 1:] & ~np.isnan(h_before[:, 1:])
    np.testing.assert_allclose(h[:, :-1][both], h_before[:, 1:][both], rtol=0, atol=1e-12)


@pytest.mark.parametrize("kind", ["uniform", "beta"])
def test_the_mean_latent_habituation_is_the_stochastic_simulators(kind):
    """Near the cap, the stochastic variant's h' falls below the noise-free recursion; the fit's Monte Carlo
    mean of h' does not (2000 participants x 50 days, no leaving)."""
    world = DynamicsConfig.model_validate({**STOCHASTIC.dynamics.model_dump(), "stochastic_kind": kind,
                                           "stochastic_width": 0.15, "stochastic_concentration": 40.0,
                                           "disengagement_increment": 0.0, "disengagement_threshold": 1.0})
    sim = simulate_mrt(world, 2000, 50, seed=21)
    args = (sim.panel.action, np.array([world.habituation_decay]), np.array([world.habituation_increment]))
    noise_free, mean = habituation_after(*args)[0][:, :-1], habituation_mean_after(*args, world)[0][:, :-1]
    simulated = sim.latent["H"][:, 1:]  # H of day t+1 is h' of day t
    near_cap = ~np.isnan(simulated) & (noise_free >= 0.9)
    assert near_cap.sum() > 10_000
    assert np.mean(simulated[near_cap] - noise_free[near_cap]) < -0.015
    assert abs(np.mean(simulated[near_cap] - mean[near_cap])) < 0.003
    everywhere = ~np.isnan(simulated)
    assert abs(np.mean(simulated[everywhere] - mean[everywhere])) < 0.002


@pytest.mark.parametrize("kind", ["uniform", "beta"])
def test_the_mean_latent_habituation_is_followed_only_while_a_participant_is_logged(kind):
    """``until``: each participant's days up to its last needed one are the same (to rounding), later ones not
    computed - a log whose participants leave early costs its logged days."""
    world = DynamicsConfig.model_validate({**STOCHASTIC.dynamics.model_dump(), "stochastic_kind": kind})
    rng = np.random.default_rng(4)
    action = rng.integers(0, 4, size=(40, 30))
    until = rng.integers(-1, 30, size=40)  # -1: a participant with no day needed
    args = (action, np.array([0.1, 0.3]), np.array([0.05, 0.2]), world)
    full, part = habituation_mean_after(*args), habituation_mean_after(*args, until=until)
    needed = np.arange(30)[None, :] <= until[:, None]
    np.testing.assert_allclose(part[:, needed], full[:, needed], rtol=1e-14, atol=1e-15)
    assert np.isnan(part[:, ~needed]).all()


def test_deterministic_leaving_is_the_set_of_values_that_explain_it():
    """The leaving days of a deterministic world are explained by a set of (decay, increment, threshold): every
    interval contains the truth, and the fitted world and each draw leave on exactly the logged days."""
    sim = simulate_mrt(DETERMINISTIC.dynamics, 50, 50, seed=1001)
    assert (sim.panel.left >= 0).sum() >= 10
    fit = fit_log(sim.panel, DETERMINISTIC.dynamics, seed=0)
    for name in ("disengagement_decay", "disengagement_increment", "disengagement_threshold"):
        e = fit.estimates[name]
        assert e.lo95 <= BY_NAME[name].value(DETERMINISTIC.dynamics) <= e.hi95, (name, e)
    worlds = [fit.dynamics] + fit.draws(5)
    rep = replay(sim.panel, worlds, np.random.default_rng(0))
    for r in range(len(worlds)):
        np.testing.assert_array_equal(rep.left[r], sim.panel.left)


def _leaving_log(world, n: int, days: int, seed: int):
    """The leaving part of a simulated MRT: ``(_Leaving, day classes)``."""
    from bots_engine.calibration.fit import _Leaving

    lv = _Leaving(simulate_mrt(world, n, days, seed=seed).panel, world, {})
    classes = np.where(lv.action > 0, np.where(dyn.is_correct(lv.action, lv.context), 1, 2), 0)
    return lv, classes


@pytest.mark.parametrize("kind", ["uniform", "beta"])
def test_the_leaving_filter_is_a_probability_and_converges_in_its_bins(kind):
    """The forward filter's kernels keep every participant's mass (stay or leave, nowhere else), many
    parameter values at once give what each gives alone, and the likelihood near the truth changes by
    little once the bins are fine (51 against 201 bins)."""
    from bots_engine.calibration.model import leave_kernels, leave_loglik_filtered

    world = load_scenario(f"stochastic-{kind}").apply(StudyConfig()).dynamics
    values = np.array([[0.1, 0.4, 0.99], [0.1, 0.4, 1.0], [0.05, 0.3, 0.8], [0.3, 0.7, 0.5], [0.0, 1.0, 0.013]])
    _, stay, leave, live = leave_kernels(*values.T, world, 51)
    total = stay.sum(axis=3) + leave
    for g in range(len(values)):
        np.testing.assert_allclose(total[g][:, live[g]], 1.0, atol=1e-9)
        assert (stay[g][:, :, ~live[g]] == 0).all()
    lv, classes = _leaving_log(world, 30, 40, seed=5)
    together = leave_loglik_filtered(classes, lv.stay, lv.leave, *values.T, world)
    alone = [leave_loglik_filtered(classes, lv.stay, lv.leave, *v, world)[0] for v in values]
    np.testing.assert_allclose(together, alone, rtol=1e-12)
    near = values[:2]  # near the truth (the others are all but impossible in the uniform world)
    coarse = leave_loglik_filtered(classes, lv.stay, lv.leave, *near.T, world, bins=51)
    fine = leave_loglik_filtered(classes, lv.stay, lv.leave, *near.T, world, bins=201)
    assert np.abs(coarse - fine).max() < 1.0, (coarse, fine)


def test_the_stochastic_leaving_fit_finds_the_best_mode_whatever_its_seed():
    """A log whose likelihood has several modes (a 12-participant pilot) is fitted at the same, best mode from
    every seed; its maximum is at least the likelihood of the true values."""
    from bots_engine.calibration.model import DROPOUT, leave_loglik_filtered

    world = STOCHASTIC.dynamics
    lv, classes = _leaving_log(world, 12, 20, seed=3)
    truth = leave_loglik_filtered(classes, lv.stay, lv.leave, *(BY_NAME[n].value(world) for n in DROPOUT), world)[0]
    found = []
    for seed in range(3):
        lv.posterior(np.random.default_rng(seed))
        best = [lv.profile_set[n][0] for n in DROPOUT]
        found.append(leave_loglik_filtered(classes, lv.stay, lv.leave, *best, world)[0])
    assert min(found) >= truth - 0.05, (found, truth)
    assert max(found) - min(found) < 0.1, found


def test_a_large_log_searches_a_subsample_and_lands_on_the_same_maximum(monkeypatch):
    """A log of more participant-days than the search's budget is searched on a drawn subsample (the basins), then
    fitted on all of it: the maximum and the interval agree with the whole log's own search."""
    from bots_engine.calibration import fit as fit_module
    from bots_engine.calibration.model import DROPOUT

    lv, _ = _leaving_log(STOCHASTIC.dynamics, 40, 40, seed=21)
    lv.posterior(np.random.default_rng(0))
    whole = dict(lv.profile_set)
    monkeypatch.setattr(fit_module, "SEARCH_ROWS", 300)  # about a quarter of this log's days
    lv.posterior(np.random.default_rng(0))
    for name in DROPOUT:
        (e0, lo0, hi0), (e1, lo1, hi1) = whole[name], lv.profile_set[name]
        width = hi0 - lo0
        assert abs(e1 - e0) < 0.1 * width and abs(lo1 - lo0) < 0.25 * width and abs(hi1 - hi0) < 0.25 * width, (
            name, whole[name], lv.profile_set[name])


def test_the_leaving_interval_is_the_profile_likelihoods():
    """With one leaving parameter free the profile likelihood is the likelihood itself: the interval is where it is
    within 1.92 of its maximum, read off a fine grid."""
    from bots_engine.calibration.fit import PROFILE_DROP, _Leaving
    from bots_engine.calibration.model import leave_loglik_filtered

    world = STOCHASTIC.dynamics
    sim = simulate_mrt(world, 40, 50, seed=8)
    fixed = {"disengagement_decay": 0.1, "disengagement_threshold": 0.99}
    lv = _Leaving(sim.panel, world, fixed)
    lv.posterior(np.random.default_rng(0))
    est, lo, hi = lv.profile_set["disengagement_increment"]
    classes = np.where(lv.action > 0, np.where(dyn.is_correct(lv.action, lv.context), 1, 2), 0)
    grid = np.linspace(0.0, 1.0, 4001)
    ll = leave_loglik_filtered(classes, lv.stay, lv.leave, np.full(grid.size, 0.1), grid, np.full(grid.size, 0.99),
                               world)
    inside = grid[ll >= ll.max() - PROFILE_DROP]
    assert abs(est - grid[ll.argmax()]) < 2e-3
    assert abs(lo - inside.min()) < 3e-3 and abs(hi - inside.max()) < 3e-3, ((lo, hi), (inside.min(), inside.max()))


def test_a_deterministic_world_is_recovered_exactly():
    sim = simulate_mrt(DETERMINISTIC.dynamics, 30, 50, seed=4)
    fit = fit_log(sim.panel, DETERMINISTIC.dynamics, seed=0)
    for p in PARAMETERS:
        e = fit.estimates[p.name]
        if p.part in ("habituation", "reward"):
            assert e.estimate == pytest.approx(p.value(DETERMINISTIC.dynamics), abs=1e-6), p.name
            assert e.identified
        if p.part == "dropout" and e.identified:
            assert e.lo95 - 1e-3 <= p.value(DETERMINISTIC.dynamics) <= e.hi95 + 1e-3, (p.name, e)
    assert fit.residual_sd < 1e-6 and fit.dynamics.variant == "deterministic"


def test_a_stochastic_world_is_recovered_within_its_stated_error(stochastic_fit):
    truth = STOCHASTIC.dynamics
    rel = {"generic_reward": 0.1, "tailored_reward": 0.1, "habituation_increment": 0.2, "habituation_decay": 0.3,
           "disengagement_increment": 0.2, "disengagement_threshold": 0.1}
    for name, tol in rel.items():
        e = stochastic_fit.estimates[name]
        true = BY_NAME[name].value(truth)
        assert e.identified, name
        assert abs(e.estimate - true) <= tol * true, (name, e.estimate, true)
        assert e.lo95 <= e.estimate <= e.hi95
    assert 0.0 <= stochastic_fit.estimates["step_noise_sd"].estimate <= 12.0


def test_the_step_noise_is_not_taken_for_latent_noise_in_the_beta_world():
    """The Beta world's latent noise leaves more residual variance than its step noise (about 100 against 25 steps^2)
    and a quiet day's Gamma noise around 0.1 steps is mostly 0, rarely in the hundreds: the weighted moment equation
    still finds the step noise (the residual variance less a replayed latent share put it at 1.6 in a median log)."""
    world = load_scenario("stochastic-beta").apply(StudyConfig()).dynamics
    e = fit_log(simulate_mrt(world, 50, 50, seed=12).panel, world, seed=0).estimates["step_noise_sd"]
    assert e.identified and 3.5 <= e.estimate <= 7.0 and e.lo95 <= world.step_noise_sd <= e.hi95, e


def test_without_latent_noise_the_step_noise_is_the_residual_variance():
    """With no latent noise and step counts far from 0 (a near-normal Gamma, nearly equal weights) the moment
    equation is the residual sum of squares over its degrees of freedom, to the weights' few per cent."""
    world = DynamicsConfig.model_validate({**STOCHASTIC.dynamics.model_dump(), "stochastic_width": 0.0,
                                           "baseline_steps": (50.0, 60.0), "step_noise_sd": 5.0})
    fit = fit_log(simulate_mrt(world, 20, 50, seed=3).panel, world, seed=0)
    s = fit.estimates["step_noise_sd"].estimate
    assert abs(s**2 / fit.residual_sd**2 - 1.0) < 0.03, (s, fit.residual_sd)
    assert fit.estimates["step_noise_sd"].lo95 < s < fit.estimates["step_noise_sd"].hi95


def test_habituation_and_disengagement_columns_are_never_read(stochastic_log):
    with_latent = stochastic_log.to_csv(with_latent=True)
    without = stochastic_log.to_csv(with_latent=False)
    a, warn = read_log(with_latent, STOCHASTIC, "log.csv")
    b, _ = read_log(without, STOCHASTIC, "log.csv")
    assert any("H, D ignored" in w for w in warn)
    # scrambling the H and D columns changes nothing either
    rows = list(csv.DictReader(io.StringIO(with_latent.decode())))
    rng = np.random.default_rng(0)
    for r in rows:
        r["H"], r["D"] = f"{rng.random():.3f}", f"{rng.random():.3f}"
    out = io.StringIO()
    w = csv.DictWriter(out, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    c, _ = read_log(out.getvalue().encode(), STOCHASTIC, "log.csv")
    fits = [_estimates(fit_log(p, STOCHASTIC.dynamics, seed=0)) for p in (a, b, c)]
    assert fits[0] == fits[1] == fits[2]


def test_the_fit_is_invariant_to_row_order_and_deterministic_from_its_seed(stochastic_log):
    text = stochastic_log.to_csv(with_latent=False).decode().splitlines()
    rng = np.random.default_rng(3)
    shuffled = [text[0]] + [text[1:][i] for i in rng.permutation(len(text) - 1)]
    a, _ = read_log("\n".join(text).encode(), STOCHASTIC, "a.csv")
    b, _ = read_log("\n".join(shuffled).encode(), STOCHASTIC, "b.csv")
    fa, fb = fit_log(a, STOCHASTIC.dynamics, seed=5), fit_log(b, STOCHASTIC.dynamics, seed=5)
    assert _estimates(fa) == _estimates(fb)
    assert _estimates(fit_log(a, STOCHASTIC.dynamics, seed=5)) == _estimates(fa)
    assert [w.model_dump() for w in fa.draws(3)] == [w.model_dump() for w in fb.draws(3)]


def test_a_parameter_the_log_cannot_inform_is_reported_not_estimated():
    """An MRT that never sends a generic message says nothing of its gain: not identified, config value kept."""
    sim = simulate_mrt(DETERMINISTIC.dynamics, 20, 40, seed=6, probabilities=np.array([0.4, 0.0, 0.3, 0.3]))
    fit = fit_log(sim.panel, DETERMINISTIC.dynamics, seed=0)
    e = fit.estimates["generic_reward"]
    assert not e.identified and "no generic message" in e.note
    assert fit.dynamics.generic_reward == DETERMINISTIC.dynamics.generic_reward
    assert any("generic_reward" in n for n in fit.notes)
    assert fit.estimates["tailored_reward"].identified


def test_fixed_parameters_are_held(stochastic_log):
    fit = fit_log(stochastic_log.panel, STOCHASTIC.dynamics, {"habituation_decay": 0.1, "wrong_tailored_reward": 0.0},
                  seed=0)
    for name in ("habituation_decay", "wrong_tailored_reward"):
        e = fit.estimates[name]
        assert e.fixed and e.estimate == e.lo95 == e.hi95 == BY_NAME[name].value(STOCHASTIC.dynamics)
    assert fit.estimates["generic_reward"].identified


def test_an_in_family_log_fits_and_a_weekly_rhythm_is_a_misfit(stochastic_log, stochastic_fit):
    checks = posterior_predictive(stochastic_fit)
    assert set(checks) == {"action_context", "by_day", "day_of_week", "engaged", "returns", "spread", "residual_sd"}
    assert verdict(checks) == "fits", {k: c.p_value for k, c in checks.items()}
    panel = stochastic_log.panel
    weekend = (np.arange(panel.days) % 7 >= 5)[None, :] & panel.observed
    odd = replace(panel, reward=np.where(weekend, panel.reward + 40.0, panel.reward))
    bad = posterior_predictive(fit_log(odd, STOCHASTIC.dynamics, seed=0))
    assert verdict(bad) == "misfit" and bad["day_of_week"].flag


def test_gains_that_differ_between_participants_are_a_misfit():
    """Each participant's correctly tailored gain scaled by exp(N(0, 0.3^2)): the spread of the participants' mean
    residuals on those days is larger than the fitted world makes it, and the days without that gain quieter."""
    sim = simulate_mrt(STOCHASTIC.dynamics, 50, 50, seed=31)
    panel = sim.panel
    factor = np.exp(0.3 * np.random.default_rng(5).standard_normal(panel.n))[:, None]
    base = np.asarray(STOCHASTIC.dynamics.baseline_steps)[np.maximum(panel.context, 0)]
    tailored = (panel.action >= 2) & (panel.action == panel.context + 2) & panel.observed
    reward = np.where(tailored, base + (panel.reward - base) * factor, panel.reward)
    checks = posterior_predictive(fit_log(replace(panel, reward=reward), STOCHASTIC.dynamics, seed=0))
    # the checks aimed at it: the spread itself, or the residual sd by action (the fit takes most of the gains'
    # spread for step noise, so the generic days come out far quieter than the fitted world makes them)
    assert verdict(checks) == "misfit" and (checks["spread"].flag or checks["residual_sd"].flag), {
        k: c.p_value for k, c in checks.items()}


# ----------------------------------------------------------------------------- bad input
def test_a_log_too_small_says_what_is_needed():
    sim = simulate_mrt(DETERMINISTIC.dynamics, 3, 5, seed=1)
    with pytest.raises(LogInputError, match="at least 4 participants"):
        read_log(sim.to_csv(), DETERMINISTIC, "tiny.csv")


def test_rows_that_disagree_name_their_line_and_column(stochastic_log):
    lines = stochastic_log.to_csv(with_latent=False).decode().splitlines()
    header = lines[0].split(",")
    bad = [lines[0]] + lines[1:]
    row = bad[5].split(",")
    row[header.index("C")] = "2"
    bad[5] = ",".join(row)
    row = bad[9].split(",")
    row[header.index("reward")] = "-3"
    bad[9] = ",".join(row)
    row = bad[12].split(",")
    row[header.index("day")] = "99"
    bad[12] = ",".join(row)
    with pytest.raises(LogInputError) as err:
        read_log("\n".join(bad).encode(), STOCHASTIC, "pilot.csv")
    text = "\n".join(err.value.problems)
    assert "line 13, column day" in text  # checked by the ingestion rules first
    with pytest.raises(LogInputError) as err:
        read_log("\n".join(bad[:12] + bad[13:]).encode(), STOCHASTIC, "pilot.csv")
    text = "\n".join(err.value.problems)
    assert "pilot.csv line 6, column C: the true context must be 0 or 1" in text
    assert "pilot.csv line 10, column reward" in text
    no_c = "\n".join(",".join(c for j, c in enumerate(r.split(",")) if j != header.index("C")) for r in lines)
    with pytest.raises(LogInputError, match="C"):
        read_log(no_c.encode(), STOCHASTIC, "pilot.csv")


def test_the_cli_fits_writes_a_scenario_that_runs_and_refuses_bad_arguments(tmp_path, stochastic_log, capsys):
    log = tmp_path / "pilot.csv"
    log.write_bytes(stochastic_log.to_csv(with_latent=False))
    out = tmp_path / "fit"
    assert main(["fit", str(log), "--scenario", "stochastic-uniform", "--out", str(out), "--draws", "3"]) == 0
    doc = json.loads((out / "fit.json").read_text())
    assert set(doc["parameters"]) == {p.name for p in PARAMETERS}
    assert doc["verdict"] in ("fits", "misfit") and doc["data"]["sha256"] and doc["seed"] == 0
    assert all({"estimate", "lo95", "hi95", "identified"} <= set(v) for v in doc["parameters"].values())
    scenario = tomllib.loads((out / "fitted.toml").read_text())
    assert scenario["name"] == "fitted-pilot" and "pilot.csv" in scenario["description"]
    assert len(list((out / "draws").glob("draw-*.toml"))) == 3
    html = (out / "report.html").read_text()
    assert "Estimates" in html and "Checks" in html and "plotly" in html
    run = tmp_path / "run"
    assert main(["run", "--scenario", str(out / "fitted.toml"), "--schedule", "R3B4", "--reps", "1", "--workers", "1",
                 "--method", "ts-update", "--out", str(run)]) == 0
    assert (run / "summary.json").exists()
    capsys.readouterr()
    assert main(["fit", str(log), "--out", str(out), "--fix", "nope=1"]) == 2
    err = capsys.readouterr().err
    assert "invalid argument" in err and "FIELD one of habituation_decay" in err
    assert main(["fit", str(log), "--out", str(out), "--fix", "habituation_decay=3"]) == 2
    assert "outside its range 0 to 1" in capsys.readouterr().err
    bad = tmp_path / "bad.csv"
    bad.write_text("participant,day,action,reward\n0,0,1,3\n")
    assert main(["fit", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "unusable decision log" in err and "Traceback" not in err


def test_a_study_is_fitted_on_its_recorded_rounds(tmp_path, capsys):
    db = mrt_study(tmp_path, 'name = "pilot"\n[schedule]\nmrt_size = 12\nsobol_size = 4\nbatch_sizes = [4]\n'
                             'episode_length = 30\n', name="s", record=False)
    assert main(["study", "fit", "--db", str(db), "--out", str(tmp_path / "f")]) == 2
    assert "no recorded rows" in capsys.readouterr().err
    assert main(["study", "simulate-round", "--db", str(db)]) == 0
    panel, config = panel_from_store(db, [0])
    assert panel.n == 12 and config.schedule.episode_length == 30
    assert main(["study", "fit", "--db", str(db), "--out", str(tmp_path / "f"), "--rounds", "0"]) == 0
    doc = json.loads((tmp_path / "f" / "fit.json").read_text())
    assert doc["data"]["study"] == "s.db" and doc["data"]["rounds"] == [0]
    assert main(["study", "fit", "--db", str(db), "--out", str(tmp_path / "f"), "--rounds", "1"]) == 2
    assert "not recorded" in capsys.readouterr().err


def test_dynamics_functions_take_parameter_arrays():
    """The fit evaluates the simulator's own functions for many parameter values at once."""
    from types import SimpleNamespace

    p = SimpleNamespace(habituation_decay=np.array([[0.1], [0.5]]), habituation_increment=np.array([[0.05], [0.2]]))
    h = dyn.next_habituation(np.full((2, 3), 0.5), np.array([True, False, True]), p)
    np.testing.assert_allclose(h, [[0.55, 0.45, 0.55], [0.7, 0.25, 0.7]])
    assert DynamicsConfig().habituation_decay == 0.1


def test_a_study_is_replanned_in_the_worlds_its_data_allow(tmp_path, capsys):
    from bots_engine.calibration.replan import Candidate, candidate_config, parse_candidates, replan, study_point
    from bots_engine.config import ConfigError
    from bots_engine.storage.store import StoreError

    db = mrt_study(tmp_path, record=False)
    with pytest.raises(StoreError, match="awaiting its data"):
        study_point(db)
    assert main(["study", "simulate-round", "--db", str(db)]) == 0
    point = study_point(db)
    assert (point.next_round, point.participants_left, point.rounds_left) == (1, 12, 3)
    with pytest.raises(ConfigError, match="12 left"):
        candidate_config(point, Candidate((4, 4), "bots-budget"))
    with pytest.raises(ConfigError, match="deep-RL"):
        candidate_config(point, Candidate((4, 4, 4), "ppo"))
    with pytest.raises(ConfigError, match="sizes"):
        parse_candidates(["4,x"], ["bots-budget"])
    cands = parse_candidates(["4,4,4", "8,4"], ["bots-budget"])
    worlds = [DynamicsConfig(), DynamicsConfig(generic_reward=80.0)]
    a = replan(point, cands, worlds)
    b = replan(point, cands, worlds)
    assert [r.to_dict() for r in a] == [r.to_dict() for r in b]  # common random numbers, reproducible
    assert all(r.returns.shape == (2,) and np.isfinite(r.gains).all() for r in a)
    before = db.read_bytes()
    out = tmp_path / "rp.json"
    assert main(["study", "replan", "--db", str(db), "--schedules", "4,4,4", "8,4", "--worlds", "2",
                 "--json", str(out)]) == 0
    assert len(json.loads(out.read_text())["candidates"]) == 2 and db.read_bytes() == before
    capsys.readouterr()
    assert main(["study", "replan", "--db", str(db), "--schedules", "5,5", "--worlds", "2"]) == 2
    assert "12 left" in capsys.readouterr().err


def test_intervals_are_never_inverted_and_round_off_is_no_misfit():
    """Two cases the recovery benchmark found: an estimate cut at a bound gave [0, -0.33]; a deterministic world's
    checks ranked round-off (1e-9 steps) against itself and called the log a misfit."""
    sim = simulate_mrt(STOCHASTIC.dynamics, 50, 50, seed=10100002)
    fit = fit_log(sim.panel, STOCHASTIC.dynamics, seed=0)
    assert all(e.lo95 <= e.estimate <= e.hi95 for e in fit.estimates.values()), fit.estimates
    exact = simulate_mrt(DETERMINISTIC.dynamics, 100, 50, seed=10030000)
    checks = posterior_predictive(fit_log(exact.panel, DETERMINISTIC.dynamics, seed=0))
    assert not checks["spread"].flag, checks["spread"].p_value


def test_an_interval_beyond_a_bound_is_not_cut_to_a_point():
    """A baseline of 0.1 steps under skewed step noise can be estimated below 0 with its whole interval there: the
    interval is the values within its width of the bound, never [0, 0] (a point with a false certainty)."""
    world = DynamicsConfig.model_validate({**STOCHASTIC.dynamics.model_dump(), "context_noise": 0.5})
    fit = fit_log(simulate_mrt(world, 30, 50, seed=3).panel, STOCHASTIC.dynamics, seed=0)
    assert fit.estimates["baseline_steps[1]"].estimate == 0.0  # the case: estimated below 0, its interval too
    for e in fit.estimates.values():
        if not e.fixed and e.identified and e.name != "context_noise":
            assert e.hi95 > e.lo95, e
