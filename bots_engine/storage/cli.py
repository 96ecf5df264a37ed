"""``bots study ...``: run a real study round by round from a study store.

    bots study new CONFIG.toml --db FILE [--name NAME]
    bots study next --db FILE --out DIR
    bots study record --db FILE LOG.csv [--replace --reason TEXT] [--allow-missing]
    bots study status --db FILE [--json]
    bots study simulate-round --db FILE
    bots study export --db FILE --out DIR
    bots study verify --db FILE [--against N:HASH|HEADLOG]  # the audit trail in full (and against a head kept elsewhere)
    bots study migrate --db FILE                # upgrade an older study file (checked first; an audit event)
    bots study adopt --db FILE --schedule 20,20 [--method M] [--space S] --reason TEXT [--by NAME] [--evidence F]

Every subcommand handles its own errors: a store problem, an invalid configuration or a rejected
decision log prints a clear message (a rejected log: a ``line / column / reason`` table of the
first :data:`MAX_SHOWN_ERRORS` problems and a count of the rest) to stderr and returns 2. A full
disk is "the disk is full", naming the file - never "the study store is damaged".
"""

from __future__ import annotations

import argparse
import json
import sqlite3
import sys
from collections.abc import Callable

from ..config import ConfigError
from ..study.summary import format_number
from .bundle import export
from .identity import Person, acting_as
from .ingest import IngestReport
from .lifecycle import audit_head, create_study, next_round, record, status, verify
from .migration import migrate
from .rehearsal import simulate_round
from .store import REMOVED, ROLES, StoreError, actor_problem, disk_failed, disk_full, disk_message

MAX_SHOWN_ERRORS = 50


def _err(text: str) -> None:
    print(text, file=sys.stderr)


def _acting(fn: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """``--as NAME``: the audit events this command writes are by NAME (checked: one line of plain text)."""

    def run(args: argparse.Namespace) -> int:
        name = getattr(args, "actor", None)
        if name is not None:
            problem = actor_problem(name)
            if problem:
                _err(f"error: --as: {problem}")
                return 2
            with acting_as(Person.local(name.strip())):  # for this command only (main() may be called in-process)
                return fn(args)
        return fn(args)

    return run


def _guarded(fn: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """Run a subcommand; StoreError / ConfigError / OSError become a message and exit status 2."""

    def run(args: argparse.Namespace) -> int:
        try:
            return fn(args)
        except StoreError as exc:
            _err(f"error: {exc}")
        except ConfigError as exc:
            _err(f"error: {getattr(exc, 'heading', 'invalid configuration')}")
            for problem in exc.problems:
                _err(f"  - {problem}")
        except OSError as exc:
            if disk_full(exc):
                _err(f"error: {disk_message(exc.filename or getattr(args, 'db', ''), exc, 'the file was not written')}")
            else:
                _err(f"error: {exc.filename or ''}: {exc.strerror or exc}")
        except sqlite3.Error as exc:  # a last line of defence: the store layer turns these into StoreErrors
            if disk_full(exc) or disk_failed(exc):
                _err(f"error: {disk_message(getattr(args, 'db', ''), exc)}")
            else:
                _err(f"error: {getattr(args, 'db', '')}: the study store is damaged ({exc})")
        return 2

    run.__name__ = fn.__name__
    return run


def _print_report(report: IngestReport) -> int:
    for w in report.warnings:
        print(f"warning: {w}")
    if report.ok:
        print(report.message)
        return 0
    _err(f"error: {report.message}")
    if report.errors and not (len(report.errors) == 1 and report.errors[0].reason == report.message):
        _err(report.format_errors(MAX_SHOWN_ERRORS))
    return 2


def cmd_new(args: argparse.Namespace) -> int:
    st = create_study(args.config, args.db, name=args.name)
    print(f"created study {st['name']!r} in {args.db}: {st['schedule']}, {st['participants_budget']} participants, "
          f"{st['rounds_total']} rounds, method {st['method']}, seed {st['seed']}")
    print(f"next: {st['next_step']}")
    _say_head(args.db)
    return 0


def cmd_next(args: argparse.Namespace) -> int:
    files = next_round(args.db, args.out)
    how = "already proposed; files rewritten from the stored proposal" if files.reused else "proposed"
    print(f"round {files.round_index} ({files.phase}, participants {files.slots.start}..{files.slots.stop - 1}) "
          f"{how}:")
    for p in files.paths:
        print(f"  {p}")
    print(f"when the cohort's episodes end: bots study record --db {args.db} LOG.csv")
    if not files.reused:
        _say_head(args.db)
    return 0


def cmd_record(args: argparse.Namespace) -> int:
    report = record(args.db, args.log, replace=args.replace, allow_missing=args.allow_missing, check_only=args.check,
                    reason=args.reason)
    code = _print_report(report)
    if code == 0 and report.status in ("recorded", "replaced"):
        _say_head(args.db)
    return code


def cmd_simulate_round(args: argparse.Namespace) -> int:
    report = simulate_round(args.db)
    code = _print_report(report)
    if code == 0 and report.status == "recorded":
        _say_head(args.db)
    return code


def cmd_status(args: argparse.Namespace) -> int:
    st = status(args.db)
    if args.json:
        print(json.dumps(st, indent=2))
        return 0
    print(f"study {st['name']!r} ({st['db']}): {st['method']}, space {st['space']}, schedule {st['schedule']}, "
          f"seed {st['seed']}")
    if st["recovered"]:
        print("note: an interrupted write was rolled back when the study was opened; the store is as it was before it")
    print(f"audit trail: {st['audit']}")
    for e in st["events"][-5:]:  # who did what, the latest last
        where = "" if e["round"] is None else f" round {e['round']}"
        print(f"  event {e['event']:>3} {e['time']} {e['kind']}{where} by {e['actor']}")
    if st.get("head"):
        print(f"audit head: {st['head']} (keep it outside the file; `bots study verify --against` it later)")
    print(f"rounds recorded {st['rounds_recorded']} of {st['rounds_total']}; participants used "
          f"{st['participants_used']} of {st['participants_budget']}")
    for r in st["rounds"]:
        print(f"  round {r['round']:>3} {r['phase']:<5} {r['size']:>4} participants  {r['status']:<8} "
              f"mean return {format_number(r['mean_return'])}")
    for a in st["amendments"]:
        print(f"amendment {a['id']} from round {a['from_round']} ({a['adopted']}, by {a['adopted_by']}): {a['change']} "
              f"- {a['reason']}")
    best = st["best"]
    if best is not None:
        values = ", ".join(f"{k} = {v:.4g}" for k, v in best["values"].items())
        print(f"best parameters so far: {values}")
        iv = best["interval"]
        if iv is not None:
            print(f"  mean return of participants given them: {format_number(iv['estimate'])}, 95% interval "
                  f"{format_number(iv['lower'])} .. {format_number(iv['upper'])} (corrected for picking the best of "
                  f"{iv['points']} evaluated points); one new participant's return: {format_number(iv['new_lower'])} "
                  f".. {format_number(iv['new_upper'])}")
    print(f"next: {st['next_step']}")
    return 0


def _anchor_of(text: str, db: str, public_key: str | None = None) -> str:
    """``--against``: an anchor ``N:HASH``, or a head log file - its last line for this study file (with
    ``public_key``: its last line signed by that key, every line for the file having to be signed)."""
    from pathlib import Path

    from .signing import load_public, signed_heads

    path = Path(text)
    if ":" in text and not path.is_file():
        if public_key:
            raise ValueError("--public-key checks the signatures of a head log: give --against the log file")
        return text
    if not path.is_file():
        raise ValueError(f"--against {text[:80]!r}: neither an anchor (<events>:<hash>, as `bots study status` prints "
                         "it) nor a head log file")
    target = str(Path(db).resolve())
    if public_key:
        heads, problems = signed_heads(path, target, load_public(public_key))
        if problems:
            raise ValueError(f"--against {text}: {problems[0]}" + (f" (and {len(problems) - 1} more line(s))"
                                                                  if len(problems) > 1 else ""))
    else:
        heads = [line.split("\t")[2].strip() for line in path.read_text(encoding="utf-8", errors="replace").splitlines()
                 if line.count("\t") in (2, 3) and line.split("\t")[1] == target]
    if not heads:
        raise ValueError(f"--against {text}: the head log holds no line for {target}")
    return heads[-1]


def _say_head(db: str) -> None:
    head = audit_head(db)
    if head:
        print(f"audit head: {head} (keep it outside the file: `bots study verify --db {db} --against {head}` "
              "detects a later rewrite or cut of the file)")


def cmd_verify(args: argparse.Namespace) -> int:
    try:
        if args.public_key and args.against is None:
            raise ValueError("--public-key goes with --against HEADLOG")
        against = None if args.against is None else _anchor_of(args.against, args.db, args.public_key)
        report = verify(args.db, against=against)
    except ValueError as exc:
        _err(f"error: {exc}")
        return 2
    print(f"{args.db}: {report['summary']}")
    for p in report["problems"][1:]:
        print(f"  also: {p}")
    if report["head"]:
        print(f"audit head: {report['head']}")
    return 0 if report["ok"] else 1


def cmd_migrate(args: argparse.Namespace) -> int:
    result = migrate(args.db)
    print(result["message"])
    if result["migrated"]:
        _say_head(args.db)
    return 0 if result["migrated"] or result["verified"] else 1


def _sizes(text: str) -> list[int]:
    try:
        sizes = [int(x) for x in str(text).split(",") if x.strip()]
    except ValueError:
        sizes = []
    if not sizes:
        raise ConfigError([f"--schedule {text!r}: give the remaining rounds' sizes, comma-separated, e.g. 20,20"])
    return sizes


def cmd_adopt(args: argparse.Namespace) -> int:
    import getpass
    from pathlib import Path

    from .amendment import adopt

    evidence = None
    if args.evidence:
        try:
            evidence = json.loads(Path(args.evidence).read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ConfigError([f"--evidence {args.evidence}: not a JSON file ({exc}); give the file `bots study replan "
                               "--json FILE` wrote"]) from None
        if not isinstance(evidence, dict):
            raise ConfigError([f"--evidence {args.evidence}: a JSON object is needed (what `bots study replan --json` "
                               "writes)"])
    try:
        by = args.by or getpass.getuser()
    except (KeyError, OSError):
        by = ""
    a = adopt(args.db, _sizes(args.schedule), args.method, args.reason, by, evidence, space=args.space)
    print(f"{args.db}: amendment {a.amendment_id} adopted from round {a.from_round}: {a.change} (by {a.adopted_by}); "
          f"schedule now {a.config.schedule.label}, method {a.config.optimiser.method}, space {a.config.policy.space}")
    print(f"next: propose round {a.from_round} with `bots study next --db {args.db} --out DIR`")
    _say_head(args.db)
    return 0


def cmd_members(args: argparse.Namespace) -> int:
    from .access import members, set_member

    if args.add and args.remove:
        raise StoreError("members: give --add PERSON --role ROLE or --remove PERSON, not both")
    if args.add:
        if not args.role:
            raise StoreError(f"members --add {args.add}: say which role with --role ({', '.join(ROLES)})")
        rows = set_member(args.db, args.add, args.role, args.name)
        print(f"{args.db}: {args.add} is now {args.role}")
        _say_head(args.db)
    elif args.remove:
        rows = set_member(args.db, args.remove, REMOVED)
        print(f"{args.db}: {args.remove} removed")
        _say_head(args.db)
    else:
        if args.role or args.name:
            raise StoreError("members: --role and --name go with --add PERSON")
        rows = members(args.db)
    if not rows:
        print("no members: an open study (from before roles) - anyone who can open the file may act on it from the "
              "command line, no one signed in to the dashboard may; make someone its owner with --add PERSON --role "
              "owner")
    for r in rows:
        shown = r["name"] if r["name"] == r["person"] else f"{r['name']} ({r['person']})"
        print(f"  {r['role']:<12} {shown}")
    return 0


def cmd_keygen(args: argparse.Namespace) -> int:
    from .signing import SigningError, generate_key

    try:
        private, public = generate_key(args.out)
    except SigningError as exc:
        _err(f"error: {exc}")
        return 2
    print(f"wrote the signing key {private} (keep it on the server only, readable by the server's user: "
          f"BOTS_AUDIT_SIGNING_KEY={private}) and the public key {public} (give it to whoever verifies: "
          f"`bots study verify --db FILE --against HEADLOG --public-key {public}`)")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    paths = export(args.db, args.out)
    print(f"wrote {len(paths)} files to {args.out}")
    if not paths.audit.ok:
        _err(f"warning: {args.db}: the audit trail is {paths.audit.summary} - the export shows the store as it is "
             "now, which is not what the study recorded; run `bots study verify`")
    return 0


def add_study_commands(subparsers: argparse._SubParsersAction) -> argparse._SubParsersAction:
    """Register ``bots study {new,next,record,status,simulate-round,export,verify,adopt,migrate}`` on the subparsers."""
    st = subparsers.add_parser("study", help="run a real study round by round from a study store (SQLite file)",
                               description="Run a real study round by round; all state lives in the --db file.")
    sub = st.add_subparsers(dest="study_command", required=True, metavar="COMMAND")

    def command(name: str, fn: Callable[[argparse.Namespace], int], help_text: str) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.add_argument("--db", required=True, metavar="FILE", help="the study store (SQLite file)")
        p.add_argument("--as", dest="actor", metavar="NAME",
                       help="who makes this change, as the audit trail records it (default: $BOTS_ACTOR, else this "
                            "computer's user and host)")
        p.set_defaults(func=_guarded(_acting(fn)))
        return p

    k = sub.add_parser("keygen", help="make an Ed25519 key pair that signs the audit head log",
                       description="Make an Ed25519 key pair: PREFIX.key signs every line of the head log "
                                   "($BOTS_AUDIT_SIGNING_KEY, with $BOTS_AUDIT_HEAD_LOG), PREFIX.pub checks them "
                                   "(`bots study verify --against HEADLOG --public-key PREFIX.pub`).")
    k.add_argument("--out", required=True, metavar="PREFIX", help="write PREFIX.key (mode 600) and PREFIX.pub")
    k.set_defaults(func=_guarded(cmd_keygen))
    p = command("new", cmd_new, "create a study store from a study config")
    p.add_argument("config", metavar="CONFIG.toml")
    p.add_argument("--name", help="study name (default: the config's name)")
    p = command("next", cmd_next, "propose the next round: write assignments.csv and prior.json")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for assignments.csv and prior.json")
    p = command("record", cmd_record, "validate a round's decision log and record it")
    p.add_argument("log", metavar="LOG.csv")
    p.add_argument("--replace", action="store_true", help="replace the data of the last recorded round (with --reason)")
    p.add_argument("--reason", help="why the recorded data are replaced (required with --replace; kept in the audit "
                                    "trail)")
    p.add_argument("--allow-missing", action="store_true",
                   help="record participants without any rows with return 0 (default: an error)")
    p.add_argument("--check", action="store_true",
                   help="check the log as recording would (errors, missing days, participants without rows) and "
                        "record nothing")
    p = command("status", cmd_status, "rounds done, participants used, best parameters so far, next step")
    p.add_argument("--json", action="store_true", help="print the status as JSON")
    command("simulate-round", cmd_simulate_round, "stand in simulated participants for the pending round")
    p = command("export", cmd_export, "write all data and a reproducibility bundle")
    p.add_argument("--out", required=True, metavar="DIR")
    v = command("verify", cmd_verify, "check the audit trail in full: every event's hash chain and content")
    v.add_argument("--against", metavar="ANCHOR|HEADLOG",
                   help="an earlier head of this file kept elsewhere (<events>:<hash>, printed after every write and "
                        "by `status`), or a head log file ($BOTS_AUDIT_HEAD_LOG): the file must extend it - this "
                        "catches a rewrite of the whole file with recomputed hashes, or a cut of its last events")
    v.add_argument("--public-key", metavar="PUB", help="with --against HEADLOG: accept only lines signed by this "
                                                        "deployment key (`bots study keygen`; $BOTS_AUDIT_SIGNING_KEY "
                                                        "signs the log)")
    p = command("adopt", cmd_adopt, "adopt a new remaining schedule (and method) between rounds - after `bots study "
                                    "replan`; recorded rounds stay as they happened; an audit event")
    p.add_argument("--schedule", required=True, metavar="SIZES",
                   help="the sizes of the rounds still to come, e.g. 20,20 (they use exactly the participants left)")
    p.add_argument("--method", help="the method from the next round on (default: the study's)")
    p.add_argument("--space", help="the parameter space from the next round on (default: the study's; another only "
                                   "right after the MRT)")
    p.add_argument("--reason", required=True, help="why the plan changes, in words the protocol amendment can quote")
    p.add_argument("--by", help="who adopts it (default: this computer's user name)")
    p.add_argument("--evidence", metavar="FILE", help="the comparison it was judged on (`bots study replan --json`), "
                                                       "stored with the amendment")
    p = command("members", cmd_members, "list who may do what in the study, or change it (each change an audit "
                                        "event): owner, designer (adopts re-plans), coordinator (proposes and "
                                        "records rounds), viewer (reads)")
    p.add_argument("--add", metavar="PERSON", help="give PERSON a role: the person id sign-in shows (SUBJECT at "
                                                   "ISSUER), email:ADDRESS, or a name used with --as")
    p.add_argument("--role", choices=ROLES, help="the role for --add")
    p.add_argument("--name", help="how PERSON is shown (default: PERSON)")
    p.add_argument("--remove", metavar="PERSON", help="take PERSON's role away (the last owner cannot be removed)")
    command("migrate", cmd_migrate, "upgrade a study file written by an older bots-engine to the current store schema "
                                    "(checked first, refused if its data do not hold together; recorded as an audit "
                                    "event); no other command upgrades a file")
    return sub
