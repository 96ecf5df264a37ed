"""``bots sweep`` and ``bots report``: a design × scenario sweep on Dask, and its operating-characteristics report.

    bots sweep SWEEP.toml --out DIR [--workers N | --scheduler NAME|ADDRESS] [--max-tasks N]
    bots report DIR --out report.html [--max-tasks N]

A sweep file or a sweep folder with a problem prints one clear message per problem and exits 2,
before any task runs: a sweep of more tasks than ``--max-tasks`` (20,000 by default), a scheduler
address that is not ``tcp://HOST:PORT``/``tls://HOST:PORT`` or a configured name
(:mod:`.schedulers`), a scheduler that does not answer, a damaged, altered or foreign results file,
a folder another sweep is running in, a full disk. Killing ``bots sweep`` loses at most the tasks
in flight: the same command resumes. Output into a pipe that closes early (``| head``) ends quietly.
"""

from __future__ import annotations

import argparse
import os
import sqlite3
import sys
import time

from ..config import ConfigError
from ..study.summary import format_number
from .schedulers import SchedulerError
from .spec import MAX_TASKS
from .store import SweepError, is_disk_full


def _quiet_stdout() -> None:
    """The reader of stdout has gone (``| head``): send the rest to /dev/null, so no later flush fails again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):
        pass  # stdout is not a file (a test's buffer)
    except Exception:  # noqa: BLE001 - io.UnsupportedOperation and the like
        pass


def _say(text: str = "", **kwargs) -> None:
    """print, flushed; a closed pipe silences the rest of the output instead of stopping the work."""
    try:
        print(text, flush=True, **kwargs)
    except BrokenPipeError:
        _quiet_stdout()


def _problems(exc: ConfigError) -> None:
    first, *rest = exc.problems or ["failed"]
    print(f"error: {first}", file=sys.stderr)
    for problem in rest:
        print(f"  - {problem}", file=sys.stderr)


def _sweep_errors(fn):
    """The sweep commands' own failures as one message (exit 2), and a closed pipe as a quiet end (exit 0)."""

    def run(args: argparse.Namespace) -> int:
        try:
            code = fn(args)
            sys.stdout.flush()
            return code
        except BrokenPipeError:
            _quiet_stdout()
            return 0
        except (SweepError, SchedulerError) as exc:
            _problems(exc)
            return 2
        except ConfigError as exc:
            from .runner import ClusterError

            if not isinstance(exc, ClusterError):
                raise
            _problems(exc)
            return 2
        except (OSError, sqlite3.Error) as exc:
            if is_disk_full(exc):
                print(f"error: the disk is full ({' '.join(str(exc).split())[:200]}); free some space and run the same "
                      "command again (what was finished before is kept)", file=sys.stderr)
                return 2
            if isinstance(exc, sqlite3.Error):
                print(f"error: SQLite: {' '.join(str(exc).split())[:200]}", file=sys.stderr)
                return 2
            raise

    run.__name__ = fn.__name__
    return run


def _check_max_tasks(args: argparse.Namespace) -> int:
    if args.max_tasks < 1:
        raise ConfigError([f"--max-tasks: must be 1 or more, got {args.max_tasks}"])
    return args.max_tasks


def _line(text: str, final: bool = False) -> None:
    if sys.stdout.isatty():
        _say("\r" + text.ljust(100), end="\n" if final else "")
    else:
        _say(text)


def cmd_sweep(args: argparse.Namespace) -> int:
    from ..provenance import engine_fingerprint
    from .runner import run_sweep
    from .schedulers import resolve
    from .spec import read_sweep

    max_tasks = _check_max_tasks(args)
    if args.workers is not None and args.workers < 1:
        raise ConfigError([f"--workers: must be 1 or more, got {args.workers}"])
    where = "a local cluster on 127.0.0.1"
    if args.scheduler is not None:
        label, address = resolve(args.scheduler)  # a bad address or name: one message, before anything else
        where = address if label == address else f"{label} ({address})"
    sweep = read_sweep(args.sweep, max_tasks=max_tasks)
    spec = sweep.spec
    unique = len({t.key for t in sweep.tasks})
    _say(f"sweep {spec.name!r}: {len(sweep.points)} design point(s) x {len(sweep.scenarios)} scenario(s) x "
         f"{len(spec.all_methods)} method(s) x {len(spec.spaces)} space(s) x {spec.repetitions} repetition(s) = "
         f"{len(sweep.tasks)} tasks ({unique} distinct); results in {args.out} (engine {engine_fingerprint()})")
    last = [0.0]

    def started(p) -> None:
        _say(f"{p.skipped} task(s) already done in {args.out}; running {p.total} on {where}"
             + (f"; Dask dashboard: {p.dashboard}" if p.dashboard else ""))

    def progress(p) -> None:
        now = time.perf_counter()
        if not sys.stdout.isatty() and p.done < p.total and now - last[0] < 5.0:
            return  # in a log: a line every 5 seconds
        last[0] = now
        eta = "" if p.eta_seconds is None else f", about {p.eta_seconds:,.0f} s left"
        bar = "#" * int(30 * p.done / max(1, p.total))
        _line(f"  [{bar:<30}] {p.done}/{p.total} tasks{f' ({p.failed} failed)' if p.failed else ''}, "
              f"{p.elapsed:,.0f} s{eta}", final=p.done == p.total)

    def warning(message: str) -> None:
        print(f"warning: {message}", file=sys.stderr, flush=True)

    outcome = run_sweep(sweep, args.out, workers=args.workers, scheduler=args.scheduler, on_progress=progress,
                        on_start=started, on_warning=warning)
    if outcome.ran == 0:
        _say(f"nothing to run: all {outcome.unique} distinct tasks were already done")
    else:
        busy = outcome.task_seconds / max(1e-9, outcome.seconds * max(1, outcome.workers))
        _say(f"ran {outcome.ran} task(s) on {outcome.workers} worker(s) in {outcome.seconds:,.1f} s "
             f"({outcome.failed} failed; workers busy {busy:.0%} of the time)")
    _say(f"wrote {', '.join(p.name for p in outcome.tables)} to {args.out}; report: bots report {args.out} --out "
         f"{args.out}/report.html")
    if sweep.spec.reference:
        from .analysis import summary_table
        from .report import load_sweep

        _say("verdicts against the reference (paired by repetition):")
        _print_verdicts(summary_table(*load_sweep(args.out, max_tasks=None)))
    return 1 if outcome.failed else 0


def cmd_report(args: argparse.Namespace) -> int:
    from .analysis import summary_table
    from .report import load_sweep, write_report

    max_tasks = _check_max_tasks(args)
    html, csv = write_report(args.folder, args.out, max_tasks=max_tasks)
    sweep, rows = load_sweep(args.folder, max_tasks)
    summary = summary_table(sweep, rows)
    print(f"wrote {html} and {csv}: {len(summary)} rows")
    _print_verdicts(summary)
    return 0


def _print_verdicts(summary) -> None:
    """One line per row: the return, and the verdict against the reference with its interval; then the MC warnings."""
    from ..export.verdict import STATUS_SHORT as words
    from ..export.verdict import format_probability
    from .report import mc_warnings

    for _, r in summary.iterrows():
        verdict = ""
        if r["verdict"]:
            ci = "" if r["gain_lo95"] != r["gain_lo95"] else f" ({r['gain_lo95']:+,.1f} to {r['gain_hi95']:+,.1f})"
            p = "" if r["p_gain_above_margin"] != r["p_gain_above_margin"] else \
                f", P(gain > {r['margin']:,.0f}) {format_probability(r['p_gain_above_margin'])}"
            verdict = f", gain {r['gain_over_reference']:+,.1f}{ci}{p}: {words.get(r['verdict'], r['verdict'])}"
        print(f"  {r['scenario']:<20} {r['design']:<24} {r['method']:<13} {r['space']:<13} "
              f"{format_number(r['study_average_return'])} ± {format_number(r['study_average_return_se'])}{verdict}")
    for w in mc_warnings(summary):
        print(f"warning: Monte Carlo error: {w}", file=sys.stderr)


def add_sweep_commands(sub: argparse._SubParsersAction, guarded) -> None:
    s = sub.add_parser("sweep", help="run a design x scenario x method sweep on Dask (resumable)",
                       description="Run every task of a sweep file on Dask distributed; results are written as "
                                   "each task finishes, and running the same command again resumes.")
    s.add_argument("sweep", metavar="SWEEP.toml")
    s.add_argument("--out", required=True, metavar="DIR", help="the sweep folder (results.sqlite and CSV tables)")
    where = s.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, help="local worker processes (default: one per core)")
    where.add_argument("--scheduler", metavar="NAME|ADDRESS",
                       help="an existing Dask scheduler: a name configured in $BOTS_DASK_SCHEDULERS (or the file "
                            "$BOTS_DASK_SCHEDULERS_FILE), or tcp://HOST:PORT / tls://HOST:PORT; it can run code in "
                            "this process: use only schedulers you trust")
    s.add_argument("--max-tasks", type=int, default=MAX_TASKS, metavar="N",
                   help=f"refuse a sweep of more than N tasks before anything runs (default {MAX_TASKS:,})")
    s.set_defaults(func=guarded(_sweep_errors(cmd_sweep)))
    r = sub.add_parser("report", help="the operating-characteristics report of a sweep folder (HTML + CSV)")
    r.add_argument("folder", metavar="DIR")
    r.add_argument("--out", required=True, metavar="FILE.html")
    r.add_argument("--max-tasks", type=int, default=MAX_TASKS, metavar="N",
                   help=f"refuse a stored sweep of more than N tasks (default {MAX_TASKS:,})")
    r.set_defaults(func=guarded(_sweep_errors(cmd_report)))
