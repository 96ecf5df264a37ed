"""The ``bots`` command line, in process via ``main`` and once as a real subprocess."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from bots_engine.cli import main
from bots_engine.config import DynamicsConfig, StudyConfig
from bots_engine.environment.oracle import optimal_return
from bots_engine.simulation import run_study

SUMMARY_KEYS = {"method", "space", "schedule", "reps", "study_average_return", "final_round_return",
                "recommended_return", "optimal_return", "wall_seconds"}


def _check_run_outputs(out, cfg: StudyConfig, reps: int):
    names = {p.name for p in out.iterdir()}
    assert {"summary.json", "rounds.csv", "participants.csv", "decisions.csv", "config.toml"} <= names
    summary = json.loads((out / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(summary)
    assert summary["reps"] == reps and summary["schedule"] == cfg.schedule.label
    assert len(summary["study_average_return"]["per_rep"]) == reps
    assert summary["optimal_return"] == pytest.approx(optimal_return(cfg.dynamics, cfg.schedule.episode_length))

    participants = pd.read_csv(out / "participants.csv")
    n = cfg.schedule.total_participants
    assert len(participants) == reps * n
    assert sorted(participants["participant"].unique()) == list(range(n))
    assert summary["study_average_return"]["mean"] == pytest.approx(participants["return"].mean(), rel=1e-9)

    rounds = pd.read_csv(out / "rounds.csv")
    assert len(rounds) == reps * cfg.schedule.num_rounds
    assert list(rounds["phase"][:4]) == ["mrt", "sobol", "bo", "bo"]

    decisions = pd.read_csv(out / "decisions.csv")
    for col in ("participant", "day", "C", "H", "D", "action", "probability", "reward"):
        assert col in decisions.columns, col
    # one row per present participant-day
    assert len(decisions) == participants["days_in_study"].sum()
    assert not decisions.duplicated(["rep", "participant", "day"]).any()
    assert decisions["day"].between(0, cfg.schedule.episode_length - 1).all()
    assert decisions["action"].between(0, 3).all()
    assert decisions["probability"].between(0, 1).all()
    per_participant = decisions.groupby(["rep", "participant"])["reward"].sum().reset_index()
    merged = per_participant.merge(participants, left_on=["rep", "participant"], right_on=["rep", "participant"])
    assert (merged["reward"] - merged["return"]).abs().max() < 1e-3
    mrt = decisions[decisions["phase"] == "mrt"]
    assert (mrt["probability"] == 0.25).all()

    assert StudyConfig.from_toml(out / "config.toml") == cfg
    return summary


def test_run_in_process(tiny_toml, tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["run", str(tiny_toml), "--reps", "2", "--out", str(out), "--workers", "1"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "study-average return" in printed and "R4B3" in printed and "wrote summary.json" in printed
    cfg = StudyConfig.from_toml(tiny_toml).with_overrides(repetitions=2)
    summary = _check_run_outputs(out, cfg, 2)
    assert summary["method"] == "turbo-qei"
    # the paired verdict against TS(Update) at the same repetitions, printed and kept in summary.json
    ts = [run_study(cfg.with_overrides(optimiser={"method": "ts-update"}), r).metrics["study_average_return"]
          for r in range(2)]
    diffs = [a - b for a, b in zip(summary["study_average_return"]["per_rep"], ts)]
    verdict = summary["verdict"]
    assert verdict["differences"] == pytest.approx(diffs) and verdict["reference"] == "TS(Update)"
    assert verdict["gain"] == pytest.approx(sum(diffs) / 2) and verdict["margin"] == 0.0
    assert "verdict: TuRBO(qEI) " in printed and f"paired gain {sum(diffs) / 2:+,.1f}" in printed
    assert main(["run", str(tiny_toml), "--reps", "1", "--margin", "-5"]) == 2
    assert "--margin -5.0: give a gain in return units from 0 to 1e9" in capsys.readouterr().err


def test_run_overrides(tiny_toml, tmp_path):
    out = tmp_path / "ts"
    rc = main(["run", str(tiny_toml), "--method", "ts-update", "--space", "beta+sigma", "--seed", "9",
               "--reps", "1", "--out", str(out)])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["method"] == "ts-update" and summary["space"] == "beta+sigma" and summary["seed"] == 9
    rounds = pd.read_csv(out / "rounds.csv")
    assert list(rounds["phase"]) == ["mrt", "ts", "ts", "ts"]


def test_run_as_subprocess(tiny_toml, tmp_path):
    exe = shutil.which("bots")
    assert exe is not None, "the bots console script is installed with the package"
    out = tmp_path / "sub"
    proc = subprocess.run([exe, "run", str(tiny_toml), "--reps", "2", "--out", str(out)], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "rep 0" in proc.stdout and "rep 1" in proc.stdout
    cfg = StudyConfig.from_toml(tiny_toml).with_overrides(repetitions=2)
    _check_run_outputs(out, cfg, 2)
    # two workers in the subprocess, one here: identical study
    local = tmp_path / "local"
    assert main(["run", str(tiny_toml), "--reps", "2", "--workers", "1", "--out", str(local)]) == 0
    a = json.loads((out / "summary.json").read_text())["study_average_return"]["per_rep"]
    b = json.loads((local / "summary.json").read_text())["study_average_return"]["per_rep"]
    assert a == b


def test_validate_good_and_bad(tiny_toml, tmp_path, capsys):
    assert main(["validate", str(tiny_toml)]) == 0
    out = capsys.readouterr().out
    assert "# valid: R4B3, 14 participants, 4 rounds" in out
    bad = tmp_path / "bad.toml"
    bad.write_text("[schedule]\nmrt_size = 0\n\n[policy]\nbeta_bounds = [0, -100]\n", encoding="utf-8")
    assert main(["validate", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "invalid configuration" in err
    assert "schedule.mrt_size" in err and "policy.beta_bounds" in err
    assert main(["validate", str(tmp_path / "missing.toml")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_validate_subprocess_exit_code(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[dynamics]\nobserved_features = ['C', 'X']\n", encoding="utf-8")
    proc = subprocess.run([sys.executable, "-m", "bots_engine.cli", "validate", str(bad)], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2
    assert "dynamics.observed_features" in proc.stderr


def test_simulate_json_disengagement_example(capsys):
    assert main(["simulate", "--actions", "3,3,2", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["terminated"] is True and data["days_in_study"] == 3
    assert data["return"] == pytest.approx(0.2)
    days = data["days"]
    assert [d["context"] for d in days] == [0, 0, 1]  # so every message is wrongly tailored
    assert [d["disengagement_after"] for d in days] == pytest.approx([0.5, 0.9, 1.0])
    assert [d["reward"] for d in days] == pytest.approx([0.1, 0.1, 0.0])
    assert [d["disengaged"] for d in days] == [False, False, True]


def test_simulate_table_and_bad_actions(capsys):
    assert main(["simulate", "--actions", "0,2"]) == 0
    out = capsys.readouterr().out
    assert "completed 2 days" in out
    assert main(["simulate", "--actions", "0,5"]) == 2
    assert "--actions" in capsys.readouterr().err
    assert main(["simulate", "--actions", "a,b"]) == 2
    assert "--actions" in capsys.readouterr().err


def test_oracle_prints_optimal_return(tiny_toml, tmp_path, capsys):
    assert main(["oracle"]) == 0
    out = capsys.readouterr().out
    assert f"optimal return: {optimal_return(DynamicsConfig(), 50):.3f}" in out
    assert "threshold" in out
    assert main(["oracle", str(tiny_toml)]) == 0
    assert f"optimal return: {optimal_return(DynamicsConfig(), 10):.3f}" in capsys.readouterr().out
    stoch = tmp_path / "stoch.toml"
    stoch.write_text('[dynamics]\nvariant = "stochastic"\n', encoding="utf-8")
    assert main(["oracle", str(stoch)]) == 0
    out = capsys.readouterr().out
    assert "no exact value" in out and "Monte Carlo lower bound" in out and " ± " in out


def test_plan_one_row_per_slot(tmp_path, capsys):
    out = tmp_path / "plan.csv"
    assert main(["plan", "--out", str(out)]) == 0
    plan = pd.read_csv(out)
    assert len(plan) == 140
    for col in ("round", "phase", "cohort_start", "cohort_end"):
        assert col in plan.columns
    assert list(plan["slot"]) == list(range(140))
    assert plan.groupby("round").size().tolist() == [10] * 14
    assert plan.loc[plan["round"] == 0, "phase"].eq("mrt").all()
    assert plan.loc[plan["round"] == 1, "phase"].eq("sobol").all()
    assert plan.loc[plan["round"] >= 2, "phase"].eq("bo").all()
    first = plan[plan["round"] == 0].iloc[0]
    assert first["cohort_start"] == "2027-01-04" and first["cohort_end"] == "2027-02-22"  # 50 days
    assert plan[plan["round"] == 1].iloc[0]["cohort_start"] == "2027-02-23"
    printed = capsys.readouterr().out
    assert "140 participant slots in 14 rounds" in printed
    assert "700 days" in printed  # 14 x 50


def test_plan_long_study_warning_and_gap(tmp_path, capsys):
    cfg = tmp_path / "long.toml"
    cfg.write_text('[schedule]\nbatch_sizes = "R26B5"\ndays_between_rounds = 5\n', encoding="utf-8")
    out = tmp_path / "p.csv"
    assert main(["plan", str(cfg), "--out", str(out)]) == 0
    plan = pd.read_csv(out)
    assert len(plan) == 140 and plan["round"].max() == 25
    assert plan[plan["round"] == 1].iloc[0]["cohort_start"] == "2027-02-28"  # 50 days + 5-day gap after 4 Jan
    captured = capsys.readouterr()
    assert "(1425 days)" in captured.out  # 26 x 50 + 25 x 5
    assert "warning: The study takes 1,425 days (3.9 years), more than two years" in captured.err
    assert "days_between_rounds = 0" not in captured.err  # a 5-day gap


def test_plan_warns_when_rounds_leave_no_days_for_analysis(tmp_path, capsys):
    cfg = tmp_path / "tight.toml"
    cfg.write_text('[schedule]\nbatch_sizes = "R4B10"\ndays_between_rounds = 0\n', encoding="utf-8")
    assert main(["plan", str(cfg), "--out", str(tmp_path / "p.csv")]) == 0
    err = capsys.readouterr().err
    assert "warning: No days between rounds (days_between_rounds = 0)" in err and "no days to collect, check and analyse" in err
    plan = pd.read_csv(tmp_path / "p.csv")
    later = plan[plan["round"] > 0]
    assert (later["parameters"] == "decided when the round comes").all() and later["beta_1"].isna().all()


def test_bad_schedule_exits_2(capsys, tmp_path):
    out = tmp_path / "never"
    assert main(["run", "--schedule", "R2B1", "--reps", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "invalid configuration" in err
    assert "schedule.batch_sizes" in err and "R2B1" in err and "R >= 3" in err
    assert not out.exists()
    assert main(["run", "--schedule", "foo", "--reps", "1"]) == 2
    assert "schedule.batch_sizes" in capsys.readouterr().err
    assert main(["run", "--reps", "0"]) == 2
    assert "repetitions" in capsys.readouterr().err


def test_output_into_a_pipe_that_closes_early_is_no_traceback(tmp_path):
    """``bots validate x.toml | head -1`` used to end in a BrokenPipeError traceback."""
    done = subprocess.run(f"{sys.executable} -m bots_engine.cli validate presets/default.toml | head -1", shell=True,
                          capture_output=True, text=True, timeout=120, cwd=str(Path(__file__).resolve().parent.parent))
    assert done.stdout.startswith("# valid:") and "Traceback" not in done.stderr, done.stderr


# ----------------------------------------------------------------------------- files that are not configs,
# configs that validate but used to crash, bounded workers
@pytest.mark.parametrize("content, message", [
    ("[a]\nb = " + "[" * 100_000 + "]" * 100_000 + "\n", "nested too deeply"),
    (b"\xff\xfe\x00binary\x89PNG", "not UTF-8"),
    ("", "the file is empty"),
    (None, "is a folder"),
])
def test_files_that_are_not_configs(tmp_path, capsys, content, message):
    path = tmp_path / "c.toml"
    if content is None:
        path.mkdir()
    elif isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content, encoding="utf-8")
    for args in (["validate", str(path)], ["run", str(path), "--reps", "1"],
                 ["study", "new", str(path), "--db", str(tmp_path / "n.db")]):
        assert main(args) == 2, args
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err, (args, err)
    assert not (tmp_path / "n.db").exists()


VALIDATED_BUT_CRASHED = {
    "baselines.dqn.hidden_sizes": {"baselines": {"dqn": {"hidden_sizes": [-1]}}},
    "baselines.dqn.buffer_size": {"baselines": {"dqn": {"buffer_size": 10**12}}},
    "baselines.ppo.actor_hidden_sizes": {"baselines": {"ppo": {"actor_hidden_sizes": [10**9]}}},
    "policy.reward_noise_sd": {"policy": {"reward_noise_sd": 1e-300}},
    "dynamics.generic_reward": {"dynamics": {"generic_reward": 1e308}},
    "schedule.batch_sizes": {"schedule": {"batch_sizes": [1_000_000_000]}},
    "dynamics.day_one_hot": {"dynamics": {"day_one_hot": True}, "schedule": {"episode_length": 365}},
    "schedule.start_date": {"schedule": {"start_date": "9999-12-01"}},
    "schedule.batch_sizes ": {"schedule": {"batch_sizes": []}},
    # 998 BO rounds of 1000: valid sizes each, but a GP on a million points never finishes
    "schedule": {"schedule": {"batch_sizes": "R1000B1000", "mrt_size": 4, "sobol_size": 3, "episode_length": 8}},
}


@pytest.mark.parametrize("field", list(VALIDATED_BUT_CRASHED))
def test_values_that_used_to_crash_a_run_are_refused_by_validation(tmp_path, capsys, field):
    import tomli_w

    path = tmp_path / "c.toml"
    path.write_text(tomli_w.dumps(VALIDATED_BUT_CRASHED[field]), encoding="utf-8")
    assert main(["validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert field.strip() in err and "Traceback" not in err


def test_workers_are_bounded(tiny_toml, capsys):
    assert main(["run", str(tiny_toml), "--reps", "1", "--workers", "-3"]) == 2
    assert "--workers: must be 1 or more" in capsys.readouterr().err
    from bots_engine.simulation.parallel import default_workers, map_in_processes

    spawned = []
    assert map_in_processes(spawned.append, [1], workers=40) == [None]  # one item: no pool of 40
    assert default_workers(40) <= (os.cpu_count() or 1)
