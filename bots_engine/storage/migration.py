"""``bots study migrate``: upgrade a study file to the current store schema - explicitly, checked, and in the audit trail.

No other command upgrades a file (:meth:`.store.StudyStore.transaction` refuses every write to an
older schema). :func:`migrate` opens the store, takes the write lock and runs
:func:`consistency_problems`; any problem refuses the upgrade, naming the first, and nothing is
written. Otherwise :meth:`.store.StudyStore.migrate_schema` upgrades the file in one transaction
and appends a ``migrate`` event (from version, to version) to the new audit chain, which must then
verify in full. An up-to-date file is left as it is, byte for byte, and the message says so.

A schema-2 file has the audit chain: it must verify in full (every link, every content hash and
the structure), and it may hold no ``adopt`` event (only schema 3 stores amendments); the upgrade
adds the ``amendments`` table.

What a schema-1 file (written before the audit chain) can be checked against, without an outside
anchor, is its own redundancy - every derived row must be what its source gives:

* the file's SQLite header (``PRAGMA user_version``) must say the same version as its ``meta``
  table, and it must have no ``migrate`` event (only a migrated store has one): a schema-2 study
  whose chain columns were dropped and whose ``schema_version`` was set back to 1 - to launder an
  edit through a silent re-hash - is refused here;
* the structure :func:`.audit.structure` checks on every store (each row covered by the event that
  wrote it, statuses and study states agreeing with the events);
* every stored log's bytes against its sha256; every proposal against its round, the schedule,
  its assignments and its prior; every round's prior against the one the study state before it
  gives;
* every recorded round **replayed** from its stored log: the log is validated again, the study
  state before the round is told the stored proposal's outcome, and the observations, returns and
  study state this gives must be the stored ones (the state's floats to 1e-9 relative, for other
  machines' rounding).

An edit made consistently everywhere - a log's bytes changed, its hash and every row derived from
it recomputed - cannot be found this way; that needs an anchor outside the file (issue 20).
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Any, cast

from ..optimisation.space import make_space
from ..policy.thompson import GaussianPrior
from . import audit
from .access import require
from .codec import prior_id
from .ingest import LogSpec, read_table, validate
from .lifecycle import _recorded_round, _study_at
from .store import SCHEMA_VERSION, STATUS_RECORDED, StoreError, StudyStore, _assignment_rows

REL_TOL, ABS_TOL = 1e-9, 1e-12


def migrate(db_path: str | Path) -> dict:
    """Upgrade ``db_path`` to :data:`SCHEMA_VERSION` (see the module docstring).

    Returns ``{"migrated", "from", "to", "message", "audit", "verified"}`` (an up-to-date file:
    ``migrated`` False, ``verified`` what its audit check found); raises :class:`StoreError` (naming
    the file and the first problem; nothing written) when the file is refused.
    """
    with StudyStore.open(db_path) as store:
        require(store, "migrate")
        start = store.version
        if start >= SCHEMA_VERSION:
            report = store.verify(full=True)
            note = "" if report.ok else f" (note: its audit trail is {report.summary} - run `bots study verify`)"
            return {"migrated": False, "from": start, "to": start, "audit": report.summary, "verified": report.ok,
                    "message": f"{db_path}: already at store schema version {start}, the current one; nothing to "
                               f"migrate - the file was not changed{note}"}
        frm, to = store.migrate_schema(consistency_problems)
        report = store.integrity
    return {"migrated": True, "from": frm, "to": to, "audit": report.summary, "verified": report.ok,
            "message": f"{db_path}: migrated from store schema version {frm} to {to}; "
                       + ("the audit chain starts at its `migrate` event" if frm < 2 else
                          "its audit chain was checked in full and goes on with a `migrate` event")
                       + f" ({report.summary})"}


def consistency_problems(store: StudyStore) -> list[str]:
    """What is wrong with an older-schema store's data, judged from the file alone (empty when they hold together)."""
    c = store.conn
    with store.reading("its schema version"):
        header = c.execute("PRAGMA user_version").fetchone()[0]
        kinds = {k for (k,) in c.execute("SELECT DISTINCT kind FROM events")}
    problems = []
    if header != store.version:
        problems.append(f"the file's SQLite header says schema version {header} but its meta table says "
                        f"{store.version}: the schema version was edited (a schema-{SCHEMA_VERSION} study whose audit "
                        "chain was removed looks like this)")
    if store.version >= 2:  # the audit chain vouches for the data: it must hold in full
        if "adopt" in kinds and store.version < 3:
            problems.append("it has an `adopt` event, which only a store of schema 3 or later has: its amendments "
                            "table was removed and its schema version set back")
        if problems:
            return problems
        with store.reading("its audit chain"):
            return audit.verify(c, full=True).problems
    if "migrate" in kinds:
        problems.append("it has a `migrate` event, which only an upgraded store has: its audit chain was removed "
                        "after an upgrade")
    if problems:
        return problems
    with store.reading("its events"):
        problems = audit.structure(c, audit.schema1_events(c))
    if problems:
        return problems
    return rederived_problems(store)


def rederived_problems(store: StudyStore) -> list[str]:
    """Every row derived from a stored log or proposal compared with what that source gives (see the module docstring)."""
    info = store.study()
    config = info.config
    names = make_space(config.policy).names
    spec = LogSpec.from_config(config)
    sizes = config.schedule.round_sizes
    c = store.conn
    with store.reading("its stored logs"):
        for sid, rnd, name, sha, size, content in c.execute(
                "SELECT source_id, round_index, file_name, sha256, size_bytes, content FROM sources ORDER BY source_id"):
            data = bytes(content)
            if hashlib.sha256(data).hexdigest() != sha or len(data) != size:
                return [f"the stored log {name!r} of round {rnd} (source {sid}) is not the file recorded: its bytes do "
                        "not match the sha256 and size stored with it"]
    for r in store.rounds():
        i = r.round_index
        where = f"round {i}"
        try:
            proposal = store.proposal(i)
            if i >= len(sizes) or r.size != sizes[i] or r.first_slot != sum(sizes[:i]):
                return [f"{where} has {r.size} participants from slot {r.first_slot}, not the schedule's"]
            if (proposal.round_index, proposal.phase, proposal.size, proposal.first_slot) != (i, r.phase, r.size,
                                                                                               r.first_slot):
                return [f"{where}'s stored proposal is not for the round it is stored as"]
            prior = cast(GaussianPrior, proposal.prior)  # the rounds of a real study have their prior
            pid = prior_id(prior)
            with store.reading(f"{where}'s prior"):
                row = c.execute("SELECT prior_json FROM priors WHERE prior_id = ?", (r.prior_id,)).fetchone()
                stored_slots = c.execute("SELECT * FROM assignments WHERE round_index = ? ORDER BY slot",
                                         (i,)).fetchall()
            if pid != r.prior_id or row is None or json.loads(row[0]) != prior.to_dict():
                return [f"{where}'s prior is not the one its proposal carries"]
            if [tuple(x) for x in stored_slots] != _assignment_rows(proposal, names, pid):
                return [f"{where}'s assignments are not the ones its proposal gives"]
            before = _study_at(store, info, i)
            if before.phase_of(i) != r.phase:
                return [f"{where} is stored as a {r.phase!r} round; the study's round {i} is {before.phase_of(i)!r}"]
            if not _close(before.current_prior().to_dict(), prior.to_dict()):
                return [f"{where}'s prior is not the one the study state before it gives"]
            if r.status != STATUS_RECORDED:
                continue
            problem = _replayed(store, info, spec, r, before, proposal)
        except StoreError as exc:
            return [f"{where}: {str(exc).split(': ', 1)[-1]}"]
        except (ValueError, TypeError, KeyError, IndexError, AttributeError) as exc:
            return [f"{where}'s stored data cannot be replayed ({type(exc).__name__}: {str(exc)[:160]})"]
        if problem:
            return [f"{where}: {problem}"]
    return []


def _replayed(store: StudyStore, info, spec: LogSpec, r, study, proposal) -> str | None:
    """Why round ``r``'s stored observations, returns or state are not what its stored log gives (None if they are)."""
    src = store.active_source(r.round_index)
    if src is None:
        return "it is marked recorded but has no active log"
    data = store.source_content(src.source_id)
    table, errors, _ = read_table(data, spec)
    if table is None:
        return f"its stored log {src.file_name!r} is no longer a usable decision log ({errors[0].reason})"
    log, errors, _ = validate(table, spec, r.slots, allow_missing=True, round_label=f"round {r.round_index}")
    if log is None:
        return f"its stored log {src.file_name!r} no longer validates (line {errors[0].line}: {errors[0].reason})"
    outcome = log.outcome(r.slots, spec.episode_length)
    study.tell(outcome, proposal=proposal)
    rec = _recorded_round(r.round_index, r, log, outcome.returns, study.state_dict(), data, src.file_name, src.sha256)
    with store.reading(f"round {r.round_index}'s data"):
        obs = store.conn.execute("SELECT slot, day, features_json, action, probability, reward, disengaged, line FROM "
                                 "observations WHERE source_id = ? ORDER BY slot, day", (src.source_id,)).fetchall()
        back = store.conn.execute("SELECT slot, return_value, days_logged, disengaged FROM returns WHERE source_id = ? "
                                  "ORDER BY slot", (src.source_id,)).fetchall()
    state = store.state_after(r.round_index)
    if src.rows != len(rec.observations) or [tuple(o) for o in obs] != [tuple(o) for o in rec.observations]:
        return f"its observations are not the rows of its stored log {src.file_name!r}"
    if [tuple(b) for b in back] != [tuple(b) for b in rec.returns]:
        return f"its returns are not the ones its stored log {src.file_name!r} gives"
    if state is None or not _close(state, rec.state):
        return "the study state stored after it is not the one its stored log gives"
    return None


def _close(a: Any, b: Any) -> bool:
    """Equal JSON values, floats to :data:`REL_TOL` (another machine's last bits), everything else exactly."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b))
    if isinstance(a, bool) or isinstance(b, bool):
        return a == b
    if isinstance(a, float) or isinstance(b, float):
        if not isinstance(a, (int, float)) or not isinstance(b, (int, float)):
            return False
        return math.isclose(a, b, rel_tol=REL_TOL, abs_tol=ABS_TOL)
    return a == b
