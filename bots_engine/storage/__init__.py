"""Running a real study: the durable SQLite study store, decision-log ingestion and the round operations.

See :mod:`.store` (the file format and its transaction rules), :mod:`.ingest` (what a decision log
must contain) and :mod:`.service` (create / next / record / status / simulate-round / export).
"""

from .ingest import IngestReport, LogError, LogSpec
from .service import (
           RoundFiles,
           create_study,
           export,
           next_round,
           record,
           simulate_round,
           status,
)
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
           "next_round",
           "record",
           "simulate_round",
           "status",
]
