"""Tables and files a study produces: summary.json, rounds.csv, participants.csv, decisions.csv,
the resolved config, and the study plan (one row per participant slot with its dates)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from ..config import ACTION_NAMES, StudyConfig, feature_names
from ..optimisation.space import make_space
from ..study.core import RoundProposal, Study
from ..study.results import StudyResult
from ..study.summary import StudySummary
from .units import has_real_unit, to_real

TWO_YEARS = 730  # days: a study longer than this is warned about


SIMULATED = "simulated run (not protocol values)"
DECIDED_LATER = "decided when the round comes"


def study_plan(config: StudyConfig, proposals: list[RoundProposal] | None = None) -> pd.DataFrame:
    """One row per participant slot: round, phase, cohort dates, and where the parameter values come from.

    A plan made before the study has no parameter values after the MRT: each later round's are
    decided when the round comes, from the data so far (``parameters``: "decided when the round
    comes"). Given ``proposals`` - a simulated run's - their values fill the columns, and the
    ``parameters`` column says they are a simulation's, so that nobody takes them for the protocol's.
    """
    space = make_space(config.policy)
    known = {p.round_index: p for p in (proposals or [])}
    phase_of = Study(config).phase_of
    rows = []
    slot = 0
    for i, size in enumerate(config.schedule.round_sizes):
        start, end = config.schedule.round_dates(i)
        prop = known.get(i)
        for b in range(size):
            row = {"slot": slot, "round": i, "phase": phase_of(i), "cohort_start": start.isoformat(),
                   "cohort_end": end.isoformat()}
            for j, name in enumerate(space.names):
                row[name] = float(prop.values[b, j]) if prop is not None and prop.values is not None else np.nan
            if i == 0:
                probs = config.policy.mrt_action_probabilities or (0.25,) * 4
                row["randomisation"] = " ".join(f"{p:g}" for p in probs)
                row["parameters"] = "none: the MRT randomises"
            else:
                row["parameters"] = SIMULATED if prop is not None and prop.values is not None else DECIDED_LATER
            rows.append(row)
            slot += 1
    return pd.DataFrame(rows)


def schedule_warnings(config: StudyConfig) -> list[str]:
    """What a coordinator should know about the calendar before adopting it."""
    s = config.schedule
    out = []
    if s.num_rounds > 1 and s.days_between_rounds == 0:
        out.append("No days between rounds (days_between_rounds = 0): each round's cohort starts the day after the "
                   "last one ends, which leaves no days to collect, check and analyse a round's data before the next "
                   "round's parameters are needed; set the gap (Design & simulate, Schedule tab; "
                   "`schedule.days_between_rounds` in the config) to the days that takes")
    if s.duration_days > TWO_YEARS:
        out.append(f"The study takes {s.duration_days:,} days ({s.duration_days / 365.25:.1f} years), more than two "
                   "years: fewer, larger rounds (or shorter episodes) would shorten it")
    return out


def rounds_table(results: list[StudyResult]) -> pd.DataFrame:
    rows = []
    for res in results:
        for r in res.rounds:
            tr = r.proposal.trust_region
            gp = r.proposal.gp
            rows.append({
                "rep": res.repetition, "round": r.round_index, "phase": r.phase, "participants": r.proposal.size,
                "mean_return": r.mean_return, "sd_return": float(r.returns.std(ddof=0)),
                "best_so_far": r.best_value, "study_average_so_far": r.cumulative_mean_return,
                "disengagement_rate": float(r.trajectory.disengaged.mean()),
                "trust_region_length": tr.state.length if tr else None,
                "trust_region_event": tr.state.last_outcome if tr else None,
                "gp_lengthscales": " ".join(f"{v:.4g}" for v in gp.lengthscales) if gp else None,
                "gp_noise_variance": gp.noise_variance if gp else None,
                "ask_seconds": r.timings["ask"], "simulate_seconds": r.timings["simulate"],
            })
            d = res.config.dynamics
            if has_real_unit(d):  # the same returns in the designer's real unit (the model's stay as they are)
                rows[-1] |= {f"mean_return_{d.real_unit}": to_real(d, r.mean_return),
                             f"study_average_so_far_{d.real_unit}": to_real(d, r.cumulative_mean_return)}
    return pd.DataFrame(rows)


def participants_table(results: list[StudyResult]) -> pd.DataFrame:
    frames = []
    for res in results:
        names = make_space(res.config.policy).names
        for r in res.rounds:
            traj = r.trajectory
            counts = np.stack([(traj.actions == a).sum(axis=1) for a in range(4)], axis=1)
            df = pd.DataFrame({"rep": res.repetition, "round": r.round_index, "phase": r.phase,
                               "participant": r.proposal.slots, "return": traj.returns,
                               "days_in_study": traj.days_in_study, "disengaged": traj.disengaged.astype(int)})
            for j, name in enumerate(names):
                df[name] = r.proposal.values[:, j] if r.proposal.values is not None else np.nan
            for a, an in enumerate(ACTION_NAMES):
                df[f"n_{an}"] = counts[:, a]
            frames.append(df)
    return pd.concat(frames, ignore_index=True)


def decisions_table(results: list[StudyResult]) -> pd.DataFrame:
    """One row per participant-day in the study: features at decision time, action, probability, reward."""
    frames = []
    for res in results:
        cols = feature_names(res.config)
        for r in res.rounds:
            t = r.trajectory
            p_idx, d_idx = np.nonzero(t.present)
            df = pd.DataFrame({"rep": res.repetition, "round": r.round_index, "phase": r.phase,
                               "participant": r.proposal.slots[p_idx], "day": d_idx})
            feats = t.features[p_idx, d_idx, 1:]
            for j, c in enumerate(cols):
                df[c] = feats[:, j]
            df["action"] = t.actions[p_idx, d_idx]
            df["probability"] = t.probabilities[p_idx, d_idx]
            df["reward"] = t.rewards[p_idx, d_idx]
            df["habituation_after"] = t.habituation[p_idx, d_idx]
            df["disengagement_after"] = t.disengagement[p_idx, d_idx]
            df["disengaged"] = (~t.learn[p_idx, d_idx]).astype(int)
            frames.append(df)
    return pd.concat(frames, ignore_index=True)


def write_outputs(config: StudyConfig, results: list[StudyResult], summary: StudySummary,
                  out_dir: str | Path) -> list[Path]:
    """Write summary.json, rounds.csv, participants.csv, decisions.csv and config.toml into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"summary": out / "summary.json", "rounds": out / "rounds.csv", "participants": out / "participants.csv",
             "decisions": out / "decisions.csv", "config": out / "config.toml"}
    paths["summary"].write_text(json.dumps(summary.to_dict(), indent=2), encoding="utf-8")
    rounds_table(results).to_csv(paths["rounds"], index=False)
    participants_table(results).to_csv(paths["participants"], index=False)
    decisions_table(results).to_csv(paths["decisions"], index=False, float_format="%.6g")
    config.save_toml(paths["config"])
    return list(paths.values())
