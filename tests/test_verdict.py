"""The verdict over paired repetitions: gain, interval, P(gain > margin), repetitions needed, tie-aware picks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from bots_engine.export.verdict import (
    MAX_REPS_NEEDED,
    Verdict,
    paired_verdict,
    probability_above,
    reps_for_half_width,
    separated_best,
)


def test_gain_interval_and_win_share_are_the_paired_t_quantities():
    design = [110.0, 95.0, 130.0, 120.0, 100.0]
    ref = [100.0, 100.0, 100.0, 100.0, 100.0]
    v = paired_verdict("A", design, "TS(Update)", ref)
    d = np.array(design) - np.array(ref)
    assert v.gain == pytest.approx(d.mean())
    assert v.se == pytest.approx(d.std(ddof=1) / math.sqrt(5))
    lo, hi = v.interval
    half = stats.t.ppf(0.975, 4) * v.se
    assert (lo, hi) == pytest.approx((d.mean() - half, d.mean() + half))
    assert v.win_share == pytest.approx(0.6)  # a tie (0) is not a win
    assert v.p_above_margin == pytest.approx(stats.t.cdf(d.mean() / v.se, 4))
    assert v.status == "undecided" and lo < 0 < hi
    assert "not distinguishable" in v.headline()


def test_probability_above_margin_moves_with_the_margin():
    assert probability_above(10.0, 2.0, 10, 10.0) == pytest.approx(0.5)
    assert probability_above(10.0, 2.0, 10, 0.0) > 0.999
    assert probability_above(10.0, 2.0, 10, 20.0) < 0.001
    assert math.isnan(probability_above(10.0, 0.0, 1, 0.0))
    assert probability_above(10.0, 0.0, 5, 0.0) == 1.0


def test_reps_for_half_width_is_the_least_n_meeting_the_width():
    for sd, w in [(100.0, 20.0), (50.0, 40.0), (300.0, 15.0)]:
        n = reps_for_half_width(sd, w)
        assert stats.t.ppf(0.975, n - 1) * sd / math.sqrt(n) <= w + 1e-9
        if n > 2 and n < 50:
            assert stats.t.ppf(0.975, n - 2) * sd / math.sqrt(n - 1) > w
    assert reps_for_half_width(0.0, 1.0) == 2
    assert reps_for_half_width(1.0, 0.0) == MAX_REPS_NEEDED


def test_one_repetition_warns_and_gives_no_interval():
    v = paired_verdict("A", [120.0], "TS", [100.0])
    assert v.interval is None and v.status == "one repetition" and v.reps_needed is None
    assert "one repetition cannot tell designs apart" in v.warning()
    assert "one repetition" in v.headline()


def test_warning_names_the_repetitions_that_would_separate_and_the_width():
    rng = np.random.default_rng(3)
    d = 5.0 + rng.normal(0, 40.0, size=6)
    v = Verdict("A", "TS", tuple(d), reference_mean=1500.0, margin=0.0, target_width=10.0)
    w = v.warning()
    assert w is not None and "needs about" in w and f"{v.reps_needed:,}" in w
    assert v.reps_needed == reps_for_half_width(v.sd, 10.0)
    if v.status == "undecided":
        assert v.reps_to_separate == reps_for_half_width(v.sd, abs(v.gain))
    # a clear, settled gain: no warning at all
    settled = Verdict("A", "TS", tuple(500.0 + rng.normal(0, 5.0, size=20)), 1500.0, target_width=30.0)
    assert settled.status == "better" and settled.warning() is None
    assert "beats" in settled.headline()


def test_default_width_is_a_share_of_the_reference_mean():
    v = paired_verdict("A", [1, 2, 3], "TS", [0, 0, 0])
    assert v.width == pytest.approx(0.0)  # the reference's mean is 0 here
    v = paired_verdict("A", [1510, 1520, 1530], "TS", [1500, 1500, 1500])
    assert v.width == pytest.approx(0.02 * 1500)


def test_convergence_ends_at_the_full_estimate():
    v = paired_verdict("A", [3.0, 5.0, 4.0, 8.0], "TS", [0.0, 0.0, 0.0, 0.0])
    conv = v.convergence()
    assert [c["reps"] for c in conv] == [2, 3, 4]
    assert conv[-1]["gain"] == pytest.approx(v.gain)
    assert (conv[-1]["lo95"], conv[-1]["hi95"]) == pytest.approx(v.interval)


def test_paired_verdict_refuses_unpaired_lengths():
    with pytest.raises(ValueError, match="pair them by repetition"):
        paired_verdict("A", [1.0, 2.0], "TS", [1.0])


def test_a_tie_gets_no_star_and_names_the_tied_options():
    # 79.12% vs 79.08% with noisy repetitions: the leader is not separated
    rng = np.random.default_rng(0)
    noise = rng.normal(0, 0.02, size=5)
    a = {r: 0.7912 + noise[r] + rng.normal(0, 0.01) for r in range(5)}
    b = {r: 0.7908 + noise[r] + rng.normal(0, 0.01) for r in range(5)}
    pick = separated_best({"R4B60": a, "R14B10": b})
    assert pick.best is None and set(pick.tied) == {"R4B60", "R14B10"}
    assert pick.describe().startswith("not distinguishable: ")


def test_a_separated_leader_gets_the_star_and_a_third_option_can_tie_with_it():
    a = {r: 100.0 + r for r in range(5)}
    b = {r: 50.0 + r for r in range(5)}
    assert separated_best({"A": a, "B": b}).best == "A"
    c = {r: 100.0 + r + (1 if r % 2 else -1) for r in range(5)}
    pick = separated_best({"A": a, "B": b, "C": c})
    assert pick.best is None and set(pick.tied) == {"A", "C"}
    assert separated_best({"A": {0: 5.0}, "B": {0: 1.0}}).best is None  # one shared repetition: no interval
    assert separated_best({}).leader is None


# ----------------------------------------------------------------------------- picks on a sweep's tables
def _sweep_with(values: dict[str, list[float]], scenarios=("default",), dynamics: dict | None = None):
    """A two-design sweep of the tiny preset whose stored study averages are ``values[design]`` (by repetition)."""
    from bots_engine.sweeps.scenarios import presets_dir
    from bots_engine.sweeps.spec import sweep_from_dict

    reps = len(next(iter(values.values())))
    data = {"name": "picks", "seed": 0, "repetitions": reps, "reference": "ts-update", "methods": ["turbo-qei"],
            "spaces": ["beta"], "scenarios": list(scenarios),
            "designs": [{"name": d, "preset": "tiny-demo.toml", "overrides": {"schedule": {"batch_sizes": d}}
                         | ({"dynamics": dynamics} if dynamics else {})} for d in values]}
    sweep = sweep_from_dict(data, presets_dir(), "test", "")
    rows = {}
    for t in sweep.tasks:
        v = values[t.design][t.repetition] if t.method == "turbo-qei" else 300.0 + t.repetition
        rows[t.key] = {"status": "done", "per_round": [v] * t.config.schedule.num_rounds,
                       "metrics": {"study_average_return": v, "post_mrt_average_return": v, "late_average_return": v,
                                   "final_round_return": v, "recommended_return": v, "disengagement_rate": 0.1,
                                   "participants": t.config.schedule.total_participants,
                                   "duration_days": t.config.schedule.duration_days}}
    return sweep, rows


def test_overlapping_designs_get_no_star_in_the_heatmap_and_are_named_tied():
    from bots_engine.sweeps.analysis import design_picks, summary_table
    from bots_engine.sweeps.report import build_report, heatmap_figures, picks_table

    noise = [0.0, 40.0, -30.0, 25.0]
    sweep, rows = _sweep_with({"R4B3": [800.0 + e for e in noise], "R6B3": [801.0 + e + (3 if k % 2 else -3)
                                                                          for k, e in enumerate(noise)]})
    summary = summary_table(sweep, rows)
    picks = design_picks(sweep, rows, summary)
    assert picks[0]["best"]["default"].best is None
    assert set(picks[0]["best"]["default"].tied) == {"R4B3", "R6B3"}
    fig = heatmap_figures(summary, sweep.spec, picks)[0]
    cells = [c for row in fig.data[0].text for c in row]
    assert not any("★" in c for c in cells) and all(c.startswith("≈") for c in cells)
    table = picks_table(picks, summary)
    assert (table["design"] == "not distinguishable: R6B3, R4B3").any()
    assert {"days", "disengaged"} <= set(table.columns)
    html = build_report("unused", loaded=(sweep, rows))
    assert "Verdict: each design against TS(Update)" in html and "not distinguishable" in html


def test_a_separated_design_gets_the_star_and_the_verdict_columns():
    from bots_engine.sweeps.analysis import design_picks, summary_table
    from bots_engine.sweeps.report import heatmap_figures

    sweep, rows = _sweep_with({"R4B3": [900.0, 905.0, 910.0, 899.0], "R6B3": [700.0, 702.0, 699.0, 705.0]},
                              scenarios=("default", "fast-habituation"))
    summary = summary_table(sweep, rows)
    picks = design_picks(sweep, rows, summary)[0]
    assert picks["best"]["default"].best == "R4B3" and picks["maxmin"].best == "R4B3"
    assert picks["quantile"].best == "R4B3"
    figs = heatmap_figures(summary, sweep.spec, [picks])
    assert figs[0].data[0].text[0][0].startswith("★") and "◆ max-min" in figs[0].data[0].y[0]
    row = summary[(summary["design"] == "R4B3") & (summary["method"] == "turbo-qei")].iloc[0]
    diffs = np.array([900.0, 905.0, 910.0, 899.0]) - (300.0 + np.arange(4))
    assert row["gain_over_reference"] == pytest.approx(diffs.mean())
    assert row["verdict"] == "better" and row["p_gain_above_margin"] > 0.999
    assert row["reps_needed"] == reps_for_half_width(diffs.std(ddof=1), 0.02 * np.mean(300.0 + np.arange(4)))


def test_the_sweep_summary_carries_the_designers_real_unit():
    from bots_engine.sweeps.analysis import summary_table

    sweep, rows = _sweep_with({"R4B3": [800.0, 810.0], "R6B3": [700.0, 705.0]},
                              dynamics={"real_unit": "steps", "real_per_model_unit": 4.0})
    summary = summary_table(sweep, rows)
    assert (summary["real_unit"] == "steps").all()
    assert summary["study_average_return_real"].tolist() == pytest.approx((summary["study_average_return"] * 4).tolist())
