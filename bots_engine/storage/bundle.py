"""The export of a real study: every table of its store as CSV and a bundle that reproduces it.

``export(db, out)`` writes ``rounds.csv``, ``assignments.csv``, ``observations.csv`` and
``returns.csv``, the bundle (config in force, manifest with package versions, every proposal, the
latest study state; for an amended study also the config it was created with and every amendment)
and every ingested decision log as received. Nothing is written outside ``out``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import cast

from ..common import utc_now
from ..config import StudyConfig, feature_names
from ..optimisation.space import make_space
from ..provenance import versions
from . import audit as audit_module
from .access import require
from .codec import dumps
from .files import inside, write_csv, write_text
from .lifecycle import amendment_summary, assignment_table
from .store import SCHEMA_VERSION, StudyRow, StudyStore, safe_file_name


class ExportedFiles(list):
    """The files :func:`export` wrote (a list of paths), with ``audit``: what checking the store found."""

    audit: audit_module.VerifyReport


def export(db_path: str | Path, out_dir: str | Path) -> ExportedFiles:
    """Write every table and a reproducibility bundle into ``out_dir``; returns the files written.

    Tables: ``rounds.csv``, ``assignments.csv``, ``observations.csv`` (one row per logged
    participant-day, features as columns), ``returns.csv`` (one row per participant). Bundle:
    ``bundle/config.toml``, ``bundle/manifest.json`` (name, seed, schema version, package versions,
    timestamps, the audit check), ``bundle/events.csv`` (the audit chain: who made each event, when, and its hash),
    ``bundle/proposals/round_<i>.json``, ``bundle/state.json`` (the latest study state;
    ``Study.from_state_dict`` resumes it) and ``logs/`` (every ingested file as received; replaced
    ones under ``logs/replaced/``). Stored file names are re-sanitised; nothing is written outside
    ``out_dir``. A store whose audit trail does not verify is still exported (to inspect it), and
    ``.audit`` of the result says so; a store too damaged to read raises :class:`StoreError` before
    any file is written.
    """
    out = Path(out_dir)
    with StudyStore.open(db_path, readonly=True) as store:
        require(store, "read")
        info = store.study()
        report = store.verify(full=True)
        with store.reading("its tables"):  # everything is read before anything is created on disk
            tables = {"rounds.csv": _rounds_table(store), "assignments.csv": assignment_table(store, info),
                      "observations.csv": _observations_table(store, info), "returns.csv": _returns_table(store, info)}
            texts = _bundle_texts(store, info, report) + _log_texts(store)
    (out / "bundle" / "proposals").mkdir(parents=True, exist_ok=True)
    (out / "logs" / "replaced").mkdir(parents=True, exist_ok=True)
    paths = ExportedFiles(write_csv(inside(out, name), *table) for name, table in tables.items())
    for parts, content in texts:
        if isinstance(content, tuple):  # (header, rows)
            paths.append(write_csv(inside(out, *parts), *content))
        else:
            paths.append(write_text(inside(out, *parts), content))
    paths.audit = report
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


def _bundle_texts(store: StudyStore, info: StudyRow, report: audit_module.VerifyReport) -> list[tuple]:
    manifest = {"name": info.name, "seed": info.seed, "repetition": info.repetition, "created": info.created,
                "created_with_bots_engine": info.package_version, "exported": utc_now(),
                "store_schema_version": SCHEMA_VERSION, "versions": versions(), "audit": report.summary,
                "audit_head": store.head(),  # keep it elsewhere: `bots study verify --against` it later
                "rounds": [{"round": r.round_index, "phase": r.phase, "status": r.status} for r in store.rounds()]}
    actor = "COALESCE(actor, ?)" if store.version >= 4 else "?"
    events = store.query(f"SELECT event_id, time, kind, round_index, {actor}, message, source_id, content_hash, "
                         "source_hash, chain_hash FROM events ORDER BY event_id",
                         (audit_module.UNKNOWN_ACTOR,)) if store.version >= 2 else []
    texts: list[tuple] = [
        (("bundle", "config.toml"), info.config_toml),
        (("bundle", "manifest.json"), json.dumps(manifest, indent=2)),
        (("bundle", "events.csv"), (["event", "time", "kind", "round", "actor", "message", "source", "content_hash",
                                     "source_hash", "chain_hash"], events))]
    if info.source_toml is not None:
        texts.append((("bundle", "config.source.toml"), info.source_toml))
    if info.amendments:  # config.toml is the configuration in force; the one the study was created with, and each change
        texts.append((("bundle", "config.created.toml"), cast(StudyConfig, info.created_config).to_toml()))
        texts.append((("bundle", "amendments.json"), json.dumps([
            {**amendment_summary(a), "evidence": a.evidence, "config": a.config.to_dict()} for a in info.amendments],
            indent=2)))
    for r in store.rounds():
        texts.append((("bundle", "proposals", f"round_{r.round_index}.json"), store.proposal_json(r.round_index)))
    state = store.latest_state()
    if state is not None:
        texts.append((("bundle", "state.json"), dumps(state)))
    return texts


def _log_texts(store: StudyStore) -> list[tuple]:
    texts = []
    for s in store.sources():
        folder = ("logs",) if s.active else ("logs", "replaced")
        name = f"round_{s.round_index}_source_{s.source_id}_{safe_file_name(s.file_name)}"
        texts.append(((*folder, name), store.source_content(s.source_id)))
    return texts
