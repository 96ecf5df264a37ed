"""How big the MRT must be: the WCLS test, the closed-form formula, the size curve and the CLI.

The agreement of simulated and closed-form power (500 MRTs per size) is measured by
``benchmarks/mrt_power.py``; these tests hold the pieces on small cases.
"""

from __future__ import annotations

import json

import numpy as np

from bots_engine.calibration.mrt_size import (
    SizeRow,
    formula_applies,
    formula_power,
    message_probability,
    size_curve,
    smallest_size,
    wcls,
)
from bots_engine.calibration.synthetic import simulate_mrt
from bots_engine.cli import main
from bots_engine.config import StudyConfig

FLAT = StudyConfig().with_overrides(dynamics=dict(
    habituation_decay=0.0, habituation_increment=0.0, disengagement_increment=0.0, variant="stochastic",
    stochastic_width=0.0, step_noise_sd=30.0, baseline_steps=(100.0, 100.0), generic_reward=3.0, tailored_reward=3.0,
    wrong_tailored_reward=3.0))


def test_wcls_estimates_the_proximal_effect_and_holds_its_level_without_one():
    big = simulate_mrt(FLAT.dynamics, 400, 50, seed=1).panel
    res = wcls(big, message_probability(FLAT))
    assert abs(res.beta - 0.9 * 3.0) < 4 * res.se and res.df == 400 - 3  # (1 - h) rho with h = 0.1
    none = FLAT.with_overrides(dynamics=dict(generic_reward=0.0, tailored_reward=0.0, wrong_tailored_reward=0.0))
    p = [wcls(simulate_mrt(none.dynamics, 30, 30, seed=s).panel, 0.75).p_value for s in range(60)]
    assert np.mean(np.array(p) < 0.05) <= 0.15  # nominal 5%; 60 MRTs


def test_the_formula_grows_with_size_and_says_where_it_does_not_apply():
    powers = [formula_power(n, 50, 0.75, 0.1) for n in (10, 20, 50, 100, 200)]
    assert all(a < b for a, b in zip(powers, powers[1:])) and powers[0] > 0.05
    assert formula_applies(FLAT) == (True, [])
    ok, why = formula_applies(StudyConfig())
    assert not ok and any("habituation" in w for w in why) and any("disengage" in w for w in why)


def test_the_size_curve_and_the_smallest_size_meeting_targets():
    out = size_curve(FLAT, [8, 40], reps=6, seed=0)
    rows = out["sizes"]
    assert [r.participants for r in rows] == [8, 40] and out["formula_applies"]
    assert all(r.formula is not None and 0 <= r.power <= 1 for r in rows)
    assert rows[1].width["generic_reward"] < rows[0].width["generic_reward"]  # more participants, narrower
    assert smallest_size(rows, power=0.0) == 8
    assert smallest_size(rows, power=1.01) is None
    assert [SizeRow.from_dict(r.to_dict()) for r in rows] == rows  # a job's JSON result reads back as the rows
    default = size_curve(StudyConfig(), [10], reps=2, seed=0, fit=False)
    assert default["sizes"][0].formula is None and not default["formula_applies"]


def test_the_cli_reports_sizes_and_refuses_bad_arguments(tmp_path, capsys):
    out = tmp_path / "m.json"
    assert main(["mrt-size", "--sizes", "8,16", "--reps", "3", "--target-power", "0.5", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert [s["participants"] for s in doc["sizes"]] == [8, 16] and "smallest_meeting_targets" in doc
    assert "not applicable" in capsys.readouterr().out
    # the study's return by MRT size (two tiny studies of each size)
    tiny = tmp_path / "tiny.toml"
    tiny.write_text('[schedule]\nmrt_size = 6\nsobol_size = 2\nbatch_sizes = [2]\nepisode_length = 10\n')
    assert main(["mrt-size", str(tiny), "--sizes", "6,8", "--reps", "2", "--returns", "2", "--workers", "1",
                 "--json", str(out)]) == 0
    returns = json.loads(out.read_text())["returns"]
    assert [r["participants"] for r in returns] == [6, 8]
    assert all(np.isfinite(r["study_average_return"]) and r["se"] is not None for r in returns)
    assert "MRT 8: study-average return" in capsys.readouterr().out
    for bad, words in ((["--sizes", "ten"], "--sizes"), (["--sizes", "2"], "4 to"), (["--reps", "1"], "--reps"),
                       (["--target-power", "2"], "--target-power")):
        assert main(["mrt-size", *bad]) == 2
        err = capsys.readouterr().err
        assert words in err and "Traceback" not in err
