"""Rehearsal: simulated participants stand in for the pending round of a real study.

The simulated cohort runs the stored proposal - the same parameters a real cohort would run -
and its decision log is written as a file and recorded through the same validation as a real
one (:func:`.lifecycle.record`), so a rehearsed study exercises the whole round protocol, and a
study rehearsed round after round reproduces the simulated study of its config exactly.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..study.simulated import simulate_round as simulate
from .access import require
from .files import atomic_open, inside, logs_dir
from .ingest import IngestReport, LogSpec, write_log_rows
from .lifecycle import record
from .store import StoreError, StudyStore


def simulate_round(db_path: str | Path) -> IngestReport:
    """Simulated participants stand in for the pending round.

    Runs ``study.simulated.simulate_round`` on the stored proposal, writes the decision log to
    ``<db>.logs/round_<i>.csv`` (floats exact) and records it through :func:`record`.
    Raises :class:`StoreError` when no round is pending.
    """
    with StudyStore.open(db_path, readonly=True) as store:
        store.require_current_schema()  # refused before simulating anything: only `bots study migrate` upgrades
        require(store, "propose")  # a rehearsal of the round's log is the coordinator's
        info = store.study()
        pending = store.pending_round()
        if pending is None:
            raise StoreError(f"{store.path}: no round is awaiting data; propose one with `bots study next` first")
        proposal = store.proposal(pending.round_index)
    traj = simulate(info.config, proposal, info.repetition)
    folder = logs_dir(db_path)
    folder.mkdir(parents=True, exist_ok=True)
    path = inside(folder, f"round_{pending.round_index}.csv")
    p_idx, d_idx = np.nonzero(traj.present)
    spec = LogSpec.from_config(info.config)
    with atomic_open(path) as fh:
        write_log_rows(fh, spec, proposal.slots[p_idx], d_idx, traj.features[p_idx, d_idx, 1:],
                       traj.actions[p_idx, d_idx], traj.probabilities[p_idx, d_idx], traj.rewards[p_idx, d_idx],
                       (~traj.learn[p_idx, d_idx]).astype(int))
    return record(db_path, path)
