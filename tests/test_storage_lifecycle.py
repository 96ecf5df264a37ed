"""A real study's life (``storage/lifecycle.py``: create, next, record, status): exactly the in-memory study, an
idempotent next, re-recording and replace, the same proposal under any thread count.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pandas as pd
import pytest
from storage_testing import bots as _bots
from storage_testing import log_csv as _csv
from storage_testing import log_rows as _rows
from storage_testing import record_rows as _record_rows
from storage_testing import store_fingerprint as _fingerprint

from bots_engine import storage
from bots_engine.config import StudyConfig
from bots_engine.simulation import iterate_study
from bots_engine.storage.ingest import LogSpec, read_table, validate
from bots_engine.storage.store import StoreError, StudyStore
from bots_engine.study.core import Study
from bots_engine.study.simulated import simulated_rounds


# ----------------------------------------------------------------------------- exact agreement with iterate_study
def test_store_study_equals_in_memory_study(tmp_path, tiny_config):
    reference = Study(tiny_config)
    ref = list(simulated_rounds(reference))
    path = tmp_path / "s.db"
    storage.create_study(tiny_config, path)
    for r in ref:
        files = storage.next_round(path, tmp_path / "out")
        assert files.round_index == r.round_index and not files.reused
        assigned = pd.read_csv(files.assignments)
        np.testing.assert_array_equal(assigned["slot"], r.proposal.slots)
        report = storage.simulate_round(path)
        assert report.status == "recorded" and report.round_index == r.round_index
    with StudyStore.open(path) as store:
        for r in ref:
            p = store.proposal(r.round_index)
            assert p.phase == r.phase and p.first_slot == r.proposal.first_slot
            for name in ("unit", "values", "beta", "noise_sd"):
                a, b = getattr(p, name), getattr(r.proposal, name)
                assert (a is None and b is None) or np.array_equal(a, b), (r.round_index, name)
            np.testing.assert_array_equal(p.prior.mean, r.proposal.prior.mean)
            np.testing.assert_array_equal(p.prior.cov, r.proposal.prior.cov)
        returns = dict(store.query("SELECT slot, return_value FROM returns"))
        final_state = store.latest_state()
    expected = np.concatenate([r.returns for r in ref])
    np.testing.assert_array_equal([returns[s] for s in range(expected.size)], expected)  # bit for bit
    assert final_state == json.loads(json.dumps(reference.state_dict()))
    st = storage.status(path)
    assert st["complete"] and st["participants_used"] == 14 and st["rounds_recorded"] == 4
    rec = reference.recommend()
    assert st["best"]["gp_mean"] == pytest.approx(rec.gp_mean)
    iv = st["best"]["interval"]
    assert iv["lower"] < iv["estimate"] < iv["upper"] and iv["new_lower"] < iv["lower"] < iv["upper"] < iv["new_upper"]
    assert iv["points"] == reference.X.shape[0] == 10
    assert iv == reference.recommendation_interval(rec).to_dict()  # the same interval wherever it is computed
    with pytest.raises(StoreError, match="complete"):
        storage.next_round(path, tmp_path / "out")


@pytest.mark.parametrize("overrides", [{"optimiser": {"method": "ts-update"}}, {"policy": {"space": "beta+sigma_a"}},
                                       {"dynamics": {"day_one_hot": True, "observed_features": ["C", "S"]}}],
                         ids=["ts-update", "beta+sigma_a", "day-one-hot"])
def test_store_study_variants_equal_in_memory(tmp_path, tiny_config, overrides):
    cfg = tiny_config.with_overrides(**overrides)
    ref = np.concatenate([r.returns for r in iterate_study(cfg)])
    path = tmp_path / "v.db"
    storage.create_study(cfg, path)
    for _ in range(cfg.schedule.num_rounds):
        files = storage.next_round(path, tmp_path / "out")
        assert storage.simulate_round(path).status == "recorded"
    with StudyStore.open(path) as store:
        returns = [v for (v,) in store.query("SELECT return_value FROM returns ORDER BY slot")]
    np.testing.assert_array_equal(returns, ref)
    prior = json.loads(files.prior.read_text())
    assert len(prior["feature_names"]) == cfg.num_features
    if "policy" in overrides:  # per-participant sigma: in assignments.csv, not one value per arm
        assert all(arm["sigma"] is None for arm in prior["arms"]) and "per participant" in prior["sigma_note"]
        table = pd.read_csv(files.assignments, float_precision="round_trip")
        np.testing.assert_array_equal(table[[f"sigma_{a}" for a in range(4)]].to_numpy(),
                                      table[[f"param_sigma_{a}" for a in range(4)]].to_numpy())


def test_deep_rl_methods_cannot_run_a_real_study(tmp_path, tiny_config):
    from bots_engine.config import ConfigError

    with pytest.raises(ConfigError, match="deep-RL baseline"):
        storage.create_study(tiny_config.with_overrides(optimiser={"method": "dqn"}), tmp_path / "rl.db")
    assert not (tmp_path / "rl.db").exists()


def test_next_is_idempotent_and_files_describe_the_round(tmp_path, db):
    before = _fingerprint(db)
    files = storage.next_round(db, tmp_path / "again")
    assert files.reused and files.round_index == 0
    assert _fingerprint(db) == before  # nothing recomputed or rewritten in the store
    prior = json.loads(files.prior.read_text())
    assert prior["round"] == 0 and prior["policy"] == "mrt" and prior["feature_names"] == ["intercept", "C", "H", "D"]
    assert prior["randomisation_probabilities"] == [0.25] * 4 and len(prior["arms"]) == 4
    assert np.array(prior["arms"][2]["cov"]).shape == (4, 4) and prior["arms"][0]["sigma"] == 25.0
    table = pd.read_csv(files.assignments)
    assert list(table["slot"]) == [0, 1, 2, 3] and (table["p_action_1"] == 0.25).all()
    assert (table["prior_id"] == prior["prior_id"]).all()
    storage.export(db, tmp_path / "early")  # an export before any data: the proposal, no observations
    rounds = pd.read_csv(tmp_path / "early" / "rounds.csv")
    assert list(rounds["status"]) == ["proposed"] and pd.read_csv(tmp_path / "early" / "observations.csv").empty
    assert json.loads((tmp_path / "early" / "bundle" / "proposals" / "round_0.json").read_text())["phase"] == "mrt"


def test_the_next_proposal_is_the_same_under_any_thread_count(study, tmp_path):
    outputs = []
    for threads in ("1", "2", "4"):
        copy = tmp_path / f"t{threads}.db"
        shutil.copyfile(study, copy)
        env = {"OMP_NUM_THREADS": threads, "MKL_NUM_THREADS": threads, "OPENBLAS_NUM_THREADS": threads}
        done = _bots("study", "next", "--db", str(copy), "--out", str(tmp_path / f"n{threads}"), env=env)
        assert done.returncode == 0, done.stderr
        outputs.append((tmp_path / f"n{threads}" / "assignments.csv").read_bytes())
    assert outputs[0] == outputs[1] == outputs[2]
    # and the same as the simulated study computes in memory (bots run)
    with StudyStore.open(tmp_path / "t1.db", readonly=True) as store:
        stored = store.proposal(2)
    cfg = StudyConfig.from_json(StudyStore.open(study, readonly=True).study().config.to_json())
    rounds = list(simulated_rounds(Study(cfg)))
    np.testing.assert_array_equal(stored.values, rounds[2].proposal.values)


# ----------------------------------------------------------------------------- recording
def test_log_for_a_round_not_yet_proposed_is_refused(tmp_path, tiny_config):
    path = tmp_path / "fresh.db"
    storage.create_study(tiny_config, path)
    report = storage.record(path, _csv(_rows(range(4))), source_name="x.csv")
    assert report.status == "rejected" and "no round is awaiting data" in report.message


def test_unusable_numbers_found_by_the_study_are_a_rejection_not_a_crash(db, monkeypatch):
    def refuse(self, outcome, proposal=None):
        raise ValueError("returns must be finite numbers")

    monkeypatch.setattr(Study, "tell", refuse)
    before = _fingerprint(db)
    report = _record_rows(db, _rows(range(4)))
    assert report.status == "rejected" and "returns must be finite numbers" in report.message
    assert _fingerprint(db) == before


def test_rerecording_is_idempotent_and_replace_rules(db, tmp_path):
    first = _csv(_rows(range(4)))
    assert storage.record(db, first, source_name="a.csv").status == "recorded"
    before = _fingerprint(db)
    again = storage.record(db, first, source_name="a-copy.csv")
    assert again.status == "unchanged" and "already recorded as round 0" in again.message
    assert again.rows == 40 and again.participants == 4
    assert _fingerprint(db) == before

    second = _csv(_rows(range(4), reward="20.0"))
    refused = storage.record(db, second, source_name="b.csv")
    assert refused.status == "rejected" and _fingerprint(db) == before
    assert "round 0 is already recorded from 'a.csv'" in refused.message and "--replace" in refused.message

    storage.next_round(db, tmp_path / "r1")  # round 1 proposed from the first data: kept as issued
    with StudyStore.open(db) as store:
        issued = store.proposal_json(1)
    proposed = _fingerprint(db)
    unexplained = storage.record(db, second, source_name="b.csv", replace=True)  # a replace needs a reason
    assert unexplained.status == "rejected" and "a replace needs a reason" in unexplained.message
    assert _fingerprint(db) == proposed  # refused: nothing written
    replaced = storage.record(db, second, source_name="b.csv", replace=True, reason="corrected export")
    assert replaced.status == "replaced" and "kept as issued" in replaced.message
    with StudyStore.open(db) as store:
        (message,) = store.query("SELECT message FROM events WHERE kind = 'replace'")[0]
    assert message.endswith("; reason: corrected export")  # the audit trail keeps why
    with StudyStore.open(db) as store:
        assert store.proposal_json(1) == issued
        assert [r for (r,) in store.query("SELECT return_value FROM returns ORDER BY slot")] == [200.0] * 4
        state = store.latest_state()
        assert [s.active for s in store.sources()] == [False, True]  # the first file is kept, inactive
    fresh = Study(StudyStore.open(db).study().config)
    fresh.tell(validate(read_table(second, LogSpec(("C", "H", "D"), 10))[0], LogSpec(("C", "H", "D"), 10),
                        range(4))[0].outcome(range(4), 10))
    assert state == json.loads(json.dumps(fresh.state_dict()))  # replayed from the state before round 0

    storage.simulate_round(db)  # round 1 recorded: round 0 is no longer the last recorded round
    late = storage.record(db, first, source_name="a.csv", replace=True, reason="corrected export")
    assert late.status == "rejected" and "only the last recorded round (round 1)" in late.message
