"""Every figure builder of bots_engine/export/charts.py on a tiny run's data: a go.Figure with the expected traces."""

from __future__ import annotations

import datetime as dt

import app_testing  # the tiny preset
import numpy as np
import plotly.graph_objects as go
import pytest

from bots_engine.export import charts
from bots_engine.export import views as V
from bots_engine.simulation import SteppedStudy


@pytest.fixture(scope="module")
def tiny_run():
    cfg = app_testing.tiny_config()
    run = SteppedStudy(cfg)
    while not run.done:
        run.step()
    run.finish()
    return cfg, run, V.round_views(run.rounds)


def _names(fig: go.Figure) -> list[str]:
    return [t.name for t in fig.data]


def test_returns_by_round(tiny_run):
    cfg, run, views = tiny_run
    rounds = [v.round_index for v in views]
    fig = charts.returns_by_round(rounds, [v.mean_return for v in views], [1.0] * 4, V.cumulative_average(views),
                                  [v.phase for v in views], {"TS(Fixed) study average": 980.0}, 1251.0)
    assert isinstance(fig, go.Figure)
    assert _names(fig) == ["mean return of the round", "MRT round", "Sobol round", "BO round",
                           "study-average return so far", "TS(Fixed) study average", "optimal ceiling"]
    assert list(fig.data[0].y) == [v.mean_return for v in views]
    # the phase colours have a legend, and each legend marker is the colour of its points and error bars
    for trace, phase in zip(fig.data[1:4], ("mrt", "sobol", "bo")):
        assert trace.marker.color == charts.PHASE_COLORS[phase] == trace.error_y.color
    assert list(fig.data[3].x) == [2, 3] and list(fig.data[3].y) == [views[2].mean_return, views[3].mean_return]
    assert fig.data[4].y[-1] == pytest.approx(run.result.metrics["study_average_return"])
    assert list(fig.data[6].y) == [1251.0, 1251.0]
    assert list(fig.layout.xaxis.ticktext) == ["0<br>MRT", "1<br>Sobol", "2<br>BO", "3<br>BO"]
    assert "step count" in fig.layout.yaxis.title.text and "model units" in fig.layout.yaxis.title.text  # what a return is
    no_refs = charts.returns_by_round(rounds, [1, 2, 3, 4], None, [1, 2, 3, 4], ["mrt", "sobol", "bo", "bo"])
    assert _names(no_refs) == ["mean return of the round", "MRT round", "Sobol round", "BO round",
                               "study-average return so far"]


def test_gp_slices_and_contour(tiny_run):
    cfg, run, views = tiny_run
    space = V.space_of(cfg)
    snap = views[3].gp
    slices = V.posterior_slices(snap, space, points=20)
    values = space.from_unit(snap.train_x)
    fig = charts.gp_slices(slices, [(values[:, j], snap.train_y) for j in range(3)])
    assert isinstance(fig, go.Figure)
    # per parameter: band top, band bottom (filled), mean, evaluated points, best point
    assert len(fig.data) == 5 * 3
    assert _names(fig)[:5] == ["+2 sd", "mean ± 2 sd", "posterior mean", "evaluated participants", "best point"]
    np.testing.assert_allclose(fig.data[2].y, slices[0]["mean"])
    np.testing.assert_allclose(fig.data[0].y, slices[0]["mean"] + 2 * slices[0]["sd"])

    surface = V.posterior_surface(snap, space, 0, 1, points=15)
    pts, rnd, ret = V.evaluated_points(views, up_to_round=2)
    tr = views[3].trust_region
    fig = charts.gp_contour(surface, pts[:, [0, 1]], rnd, ret, ((tr.lower[0], tr.lower[1]), (tr.upper[0], tr.upper[1])),
                            (tr.center[0], tr.center[1]), views[3].values[:, [0, 1]])
    assert _names(fig) == ["posterior mean", "evaluated (colour = round)", "proposed in this round", "trust region",
                           "trust-region centre"]
    assert isinstance(fig.data[0], go.Contour) and np.asarray(fig.data[0].z).shape == (15, 15)
    assert list(fig.data[1].marker.color) == rnd.tolist()
    assert list(fig.data[1].marker.colorbar.tickvals) == sorted(set(rnd.tolist()))  # whole rounds, not 0.5, 1.5
    assert fig.data[3].x[0] == tr.lower[0] and fig.data[3].x[1] == tr.upper[0]
    # points at the bounds (beta = -100 or 0) are drawn whole: the axes reach a little beyond the cube
    assert fig.layout.xaxis.range[0] < -100 < 0 < fig.layout.xaxis.range[1]
    assert fig.layout.xaxis.title.text == "β₁" and fig.layout.yaxis.title.text == "β₂"
    plain = charts.gp_contour(surface)
    assert _names(plain) == ["posterior mean"]


def test_trust_region_and_proposals(tiny_run):
    cfg, run, views = tiny_run
    with_tr = [v for v in views if v.trust_region is not None]
    states = [v.trust_region.state for v in with_tr]
    fig = charts.trust_region_lengths([v.round_index for v in with_tr], [s.length for s in states],
                                      [s.last_outcome for s in states], states[0].length_min, states[0].length_max)
    assert _names(fig) == ["side length", "restart below", "maximum"]
    assert list(fig.data[0].y) == [s.length for s in states]
    # log-axis ticks at the lengths themselves, each labelled once ("0.8", not "2, 1, 5, 2, 0.1")
    ticks = list(fig.layout.yaxis.tickvals)
    assert ticks == sorted(set(ticks)) and {s.length for s in states} <= set(ticks)
    assert list(fig.layout.yaxis.ticktext) == [f"{v:.3g}" for v in ticks]
    values, rounds, returns = V.evaluated_points(views)
    best = V.best_so_far(views)
    fig = charts.proposals_over_rounds(rounds, values, V.space_of(cfg).labels, returns, best)
    assert _names(fig) == ["participant", "best so far"] * 3
    assert list(fig.data[0].x) == rounds.tolist() and list(fig.data[2].y) == values[:, 1].tolist()


def test_participant_and_cohort_days(tiny_run):
    cfg, run, views = tiny_run
    t = run.rounds[2].trajectory
    days = np.nonzero(t.present[0])[0]
    fig = charts.participant_days(days, t.actions[0, days], t.habituation[0, days], t.disengagement[0, days],
                                  t.rewards[0, days], "participant", 0.99)
    assert _names(fig) == ["action", "habituation h", "disengagement risk d", "disengagement threshold", "reward"]
    assert list(fig.data[4].y) == t.rewards[0, days].tolist()
    fig = charts.cohort_days(t.actions, t.habituation, t.disengagement, t.rewards, t.present, "cohort", 0.99)
    assert _names(fig)[:5] == list(charts.ACTION_LABELS) + ["left the study"]
    counts = sum(np.asarray(fig.data[a].y) for a in range(4)) + np.asarray(fig.data[4].y)
    assert set(counts.tolist()) == {t.actions.shape[0]}  # every participant is counted once a day


def test_cohort_means_end_when_the_cohort_has_left():
    """Mean h and d are of those still in: on days when nobody is left there is no mean (not a drop to 0)."""
    present = np.array([[True, True, False, False], [True, False, False, False]])
    h = np.array([[0.2, 0.3, 0.0, 0.0], [0.4, 0.0, 0.0, 0.0]])
    acts = np.where(present, 1, -1)
    fig = charts.cohort_days(acts, h, h, np.zeros((2, 4)), present, "cohort")
    mean_h = next(t for t in fig.data if t.name == "mean habituation h")
    np.testing.assert_allclose(np.asarray(mean_h.y, dtype=float)[:2], [0.3, 0.3])
    assert np.isnan(np.asarray(mean_h.y, dtype=float)[2:]).all()


def test_return_distributions(tiny_run):
    cfg, run, views = tiny_run
    fig = charts.return_distributions([v.round_index for v in views], [v.returns for v in views],
                                      [float(v.disengaged.mean()) for v in views], [v.phase for v in views])
    assert [type(t) for t in fig.data] == [go.Violin] * 4 + [go.Scatter] * 3 + [go.Bar]
    assert list(fig.data[2].y) == views[2].returns.tolist()
    assert all(t.spanmode == "hard" for t in fig.data[:4])  # the density stops at the data: no negative returns
    assert _names(fig)[4:7] == ["MRT round", "Sobol round", "BO round"]  # the phase colours' legend
    assert list(fig.data[7].y) == [float(v.disengaged.mean()) for v in views]


def test_schedule_comparison_orders_by_rounds():
    rows = [{"method": "TuRBO(qEI)", "schedule": "R14B10", "rounds": 14, "mean": 2700.0, "se": 30.0},
            {"method": "TuRBO(qEI)", "schedule": "R4B60", "rounds": 4, "mean": 2300.0, "se": 50.0},
            {"method": "TS(Fixed)", "schedule": "R14B10", "rounds": 14, "mean": 1550.0, "se": 5.0}]
    fig = charts.schedule_comparison(rows, 3100.0)
    assert _names(fig) == ["TuRBO(qEI) ± 1 SE", "TuRBO(qEI)", "TS(Fixed) ± 1 SE", "TS(Fixed)", "optimal ceiling"]
    assert list(fig.data[1].x) == ["R4B60", "R14B10"] and list(fig.data[1].y) == [2300.0, 2700.0]
    assert list(fig.data[0].y) == [2350.0, 2730.0, 2670.0, 2250.0]  # band: upper left to right, lower back
    assert list(fig.layout.xaxis.categoryarray) == ["R4B60", "R14B10"]
    assert _names(charts.schedule_comparison(rows[:1]))[-1] == "TuRBO(qEI)"


def test_toy_curves():
    curves = {"ts": np.ones((2, 5)), "ts_as_run": np.ones((2, 5)), "bots": np.arange(10.0).reshape(2, 5),
              "bots_as_run": np.zeros((2, 5)), "bots_beta": np.zeros((2, 7)), "q_learning": np.ones((2, 5)),
              "q_learning_as_run": np.ones((2, 5))}
    fig = charts.toy_curves(curves, 109.0, "MDP 2")
    assert len(fig.data) == 7
    assert _names(fig)[-1] == "optimal return" and "BOTS (episodes as run)" in _names(fig)
    bots = next(t for t in fig.data if t.name == "BOTS (policy learned so far)")
    assert list(bots.y) == [2.5, 3.5, 4.5, 5.5, 6.5]


def test_plan_timeline(tiny_run):
    cfg, _, _ = tiny_run
    rows = []
    for i, size in enumerate(cfg.schedule.round_sizes):
        start, end = cfg.schedule.round_dates(i)
        rows.append({"round": i, "phase": ["mrt", "sobol", "bo", "bo"][i], "participants": size, "start": start,
                     "end": end})
    fig = charts.plan_timeline(rows)
    assert _names(fig) == ["MRT", "Sobol", "BO"]
    bo = fig.data[2]
    assert list(bo.base) == [rows[2]["start"].isoformat(), rows[3]["start"].isoformat()]
    assert list(bo.x) == [cfg.schedule.episode_length * 86_400_000] * 2
    assert rows[0]["start"] == dt.date(2027, 1, 4)


def test_a_fit_check_draws_the_log_against_the_replays():
    from bots_engine.export import charts as C

    days = C.fit_check("mean step count by day", [0, 1, 2], [10, 12, 11], [10, 11, 11], [8, 9, 9], [12, 13, 13],
                       "day", "steps", 0.4, False)
    assert [t.name for t in days.data] == ["fitted world: 95% of replays", "fitted world: mean of replays", "the log"]
    assert days.data[0].fill == "toself" and "p = 0.400: consistent" in days.layout.title.text
    cells = C.fit_check("spread", ["participants"], [7.0], [3.0], [2.0], [4.0], "", "sd", 0.001, True)
    assert cells.data[0].error_y.array == (1.0,) and cells.data[0].error_y.arrayminus == (1.0,)
    assert "misfit" in cells.layout.title.text and cells.data[-1].y == (7.0,)


def test_the_mrt_size_curves_show_power_beside_the_formula_and_the_targets():
    from bots_engine.export import charts as C

    rows = [{"participants": n, "power": p, "power_se": 0.02, "formula_power": f,
             "identified_share": {"generic_reward": i, "habituation_decay": i - 0.1}}
            for n, p, f, i in ((10, 0.3, 0.32, 0.6), (20, 0.6, 0.58, 0.9), (40, 0.9, 0.91, 1.0))]
    fig = C.mrt_size_curves(rows, target_power=0.8, target_identified=0.9)
    names = [t.name for t in fig.data]
    assert names == ["simulated (WCLS), ±2 MC se", "closed-form formula", "least share identified", "target power",
                     "target share"]
    assert fig.data[0].error_y.array == (0.04, 0.04, 0.04)
    assert [round(v, 6) for v in fig.data[2].y] == [0.5, 0.8, 0.9]
    without = C.mrt_size_curves([{**r, "formula_power": None} for r in rows])
    assert [t.name for t in without.data] == ["simulated (WCLS), ±2 MC se", "least share identified"]
