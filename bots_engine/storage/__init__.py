"""Running a real study: the durable SQLite study store, decision-log ingestion and the round operations.

See :mod:`.store` (the file format and its transaction rules), :mod:`.ingest` (what a decision log
must contain), :mod:`.lifecycle` (create / next / record / status), :mod:`.rehearsal` (simulated
participants for a round), :mod:`.bundle` (the export of all data and a reproducibility bundle) and
:mod:`.migration` (the explicit, checked upgrade of an older study file).
"""

from .bundle import export
from .ingest import IngestReport, LogError, LogSpec
from .lifecycle import RoundFiles, create_study, next_round, record, status, verify
from .migration import migrate
from .rehearsal import simulate_round
from .store import SCHEMA_VERSION, StoreError, StudyStore

__all__ = [
    "SCHEMA_VERSION",
    "IngestReport",
    "LogError",
    "LogSpec",
    "RoundFiles",
    "StoreError",
    "StudyStore",
    "create_study",
    "export",
    "migrate",
    "next_round",
    "record",
    "simulate_round",
    "status",
    "verify",
]
