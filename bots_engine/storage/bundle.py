"""The export of a real study: every table of its store as CSV and a bundle that reproduces it.

``export(db, out)`` writes ``rounds.csv``, ``assignments.csv``, ``observations.csv`` and
``returns.csv``, the bundle (config, manifest with package versions, every proposal, the latest
study state) and every ingested decision log as received. Nothing is written outside ``out``.
"""

from __future__ import annotations

import json
from pathlib import Path

from ..config import feature_names
from ..optimisation.space import make_space
from ..provenance import versions
from .codec import dumps
from .files import inside, write_csv, write_text
from .lifecycle import assignment_table
from .store import SCHEMA_VERSION, StudyRow, StudyStore, safe_file_name, utc_now


def export(db_path: str | Path, out_dir: str | Path) -> list[Path]:
    """Write every table and a reproducibility bundle into ``out_dir``; returns the files written.

    Tables: ``rounds.csv``, ``assignments.csv``, ``observations.csv`` (one row per logged
    participant-day, features as columns), ``returns.csv`` (one row per participant). Bundle:
    ``bundle/config.toml``, ``bundle/manifest.json`` (name, seed, schema version, package versions,
    timestamps), ``bundle/proposals/round_<i>.json``, ``bundle/state.json`` (the latest study
    state; ``Study.from_state_dict`` resumes it) and ``logs/`` (every ingested file as received;
    replaced ones under ``logs/replaced/``). Stored file names are re-sanitised; nothing is written
    outside ``out_dir``.
    """
    out = Path(out_dir)
    (out / "bundle" / "proposals").mkdir(parents=True, exist_ok=True)
    (out / "logs" / "replaced").mkdir(parents=True, exist_ok=True)
    with StudyStore.open(db_path, readonly=True) as store:
        info = store.study()
        paths = [write_csv(inside(out, "rounds.csv"), *_rounds_table(store)),
                 write_csv(inside(out, "assignments.csv"), *assignment_table(store, info)),
                 write_csv(inside(out, "observations.csv"), *_observations_table(store, info)),
                 write_csv(inside(out, "returns.csv"), *_returns_table(store, info))]
        paths += _write_bundle(store, info, out)
        paths += _write_logs(store, out)
    return paths


def _rounds_table(store: StudyStore) -> tuple[list, list]:
    header = ["round", "phase", "size", "first_slot", "last_slot", "status", "prior_id", "proposed", "recorded",
              "mean_return", "source_file", "source_sha256", "trust_region_length", "gp_noise_variance"]
    means = dict(store.query("SELECT round_index, AVG(return_value) FROM returns GROUP BY round_index"))
    sources = {s.round_index: s for s in store.sources(active_only=True)}
    rows = []
    for r in store.rounds():
        prop = json.loads(store.proposal_json(r.round_index))
        src = sources.get(r.round_index)
        tr, gp = prop.get("trust_region"), prop.get("gp")
        rows.append([r.round_index, r.phase, r.size, r.first_slot, r.first_slot + r.size - 1, r.status, r.prior_id,
                     r.created, r.recorded, means.get(r.round_index), src and src.file_name, src and src.sha256,
                     tr["state"]["length"] if tr else None, gp["noise_variance"] if gp else None])
    return header, rows


def _observations_table(store: StudyStore, info: StudyRow) -> tuple[list, list]:
    feats = feature_names(info.config)
    header = ["round", "participant", "day", *feats, "action", "probability", "reward", "disengaged", "source_file",
              "line"]
    rows = []
    for r in store.query("SELECT o.round_index, o.slot, o.day, o.features_json, o.action, o.probability, o.reward, "
                         "o.disengaged, s.file_name, o.line FROM observations o JOIN sources s USING (source_id) "
                         "ORDER BY o.slot, o.day"):
        rows.append([*r[:3], *json.loads(r[3]), *r[4:]])
    return header, rows


def _returns_table(store: StudyStore, info: StudyRow) -> tuple[list, list]:
    names = list(make_space(info.config.policy).names)
    header = ["participant", "round", "phase", "return", "days_logged", "disengaged", *names]
    rows = []
    for slot, rnd, phase, value, days, gone, values_json in store.query(
            "SELECT r.slot, r.round_index, a.phase, r.return_value, r.days_logged, r.disengaged, a.values_json "
            "FROM returns r JOIN assignments a USING (slot) ORDER BY r.slot"):
        values = json.loads(values_json) if values_json else {}
        rows.append([slot, rnd, phase, value, days, gone, *(values.get(n) for n in names)])
    return header, rows


def _write_bundle(store: StudyStore, info: StudyRow, out: Path) -> list[Path]:
    manifest = {"name": info.name, "seed": info.seed, "repetition": info.repetition, "created": info.created,
                "created_with_bots_engine": info.package_version, "exported": utc_now(),
                "store_schema_version": SCHEMA_VERSION, "versions": versions(),
                "rounds": [{"round": r.round_index, "phase": r.phase, "status": r.status} for r in store.rounds()]}
    paths = [write_text(inside(out, "bundle", "config.toml"), info.config_toml),
             write_text(inside(out, "bundle", "manifest.json"), json.dumps(manifest, indent=2))]
    if info.source_toml is not None:
        paths.append(write_text(inside(out, "bundle", "config.source.toml"), info.source_toml))
    for r in store.rounds():
        paths.append(write_text(inside(out, "bundle", "proposals", f"round_{r.round_index}.json"),
                                 store.proposal_json(r.round_index)))
    state = store.latest_state()
    if state is not None:
        paths.append(write_text(inside(out, "bundle", "state.json"), dumps(state)))
    return paths


def _write_logs(store: StudyStore, out: Path) -> list[Path]:
    paths = []
    for s in store.sources():
        folder = ("logs",) if s.active else ("logs", "replaced")
        name = f"round_{s.round_index}_source_{s.source_id}_{safe_file_name(s.file_name)}"
        paths.append(write_text(inside(out, *folder, name), store.source_content(s.source_id)))
    return paths
