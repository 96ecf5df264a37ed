"""``bots sweep`` and ``bots report``: a design × scenario sweep on Dask, and its operating-characteristics report.

    bots sweep SWEEP.toml --out DIR [--workers N | --scheduler ADDRESS]
    bots report DIR --out report.html

A sweep file or a sweep folder with a problem prints one clear message per problem and exits 2,
before any task runs. Killing ``bots sweep`` loses at most the tasks in flight: the same command
resumes.
"""

from __future__ import annotations

import argparse
import sys
import time

from ..config import ConfigError
from ..study.summary import format_number


def _line(text: str, final: bool = False) -> None:
    if sys.stdout.isatty():
        print("\r" + text.ljust(100), end="\n" if final else "", flush=True)
    else:
        print(text, flush=True)


def cmd_sweep(args: argparse.Namespace) -> int:
    from ..provenance import engine_fingerprint
    from .runner import run_sweep
    from .spec import read_sweep

    sweep = read_sweep(args.sweep)
    if args.workers is not None and args.workers < 1:
        raise ConfigError([f"--workers: must be 1 or more, got {args.workers}"])
    spec = sweep.spec
    unique = len({t.key for t in sweep.tasks})
    print(f"sweep {spec.name!r}: {len(sweep.points)} design point(s) x {len(sweep.scenarios)} scenario(s) x "
          f"{len(spec.all_methods)} method(s) x {len(spec.spaces)} space(s) x {spec.repetitions} repetition(s) = "
          f"{len(sweep.tasks)} tasks ({unique} distinct); results in {args.out} (engine {engine_fingerprint()})",
          flush=True)
    last = [0.0]

    def started(p) -> None:
        where = args.scheduler or "a local cluster on 127.0.0.1"
        print(f"{p.skipped} task(s) already done in {args.out}; running {p.total} on {where}"
              + (f"; Dask dashboard: {p.dashboard}" if p.dashboard else ""), flush=True)

    def progress(p) -> None:
        now = time.perf_counter()
        if not sys.stdout.isatty() and p.done < p.total and now - last[0] < 5.0:
            return  # in a log: a line every 5 seconds
        last[0] = now
        eta = "" if p.eta_seconds is None else f", about {p.eta_seconds:,.0f} s left"
        bar = "#" * int(30 * p.done / max(1, p.total))
        _line(f"  [{bar:<30}] {p.done}/{p.total} tasks{f' ({p.failed} failed)' if p.failed else ''}, "
              f"{p.elapsed:,.0f} s{eta}", final=p.done == p.total)

    outcome = run_sweep(sweep, args.out, workers=args.workers, scheduler=args.scheduler, on_progress=progress,
                        on_start=started)
    if outcome.ran == 0:
        print(f"nothing to run: all {outcome.unique} distinct tasks were already done")
    else:
        busy = outcome.task_seconds / max(1e-9, outcome.seconds * max(1, outcome.workers))
        print(f"ran {outcome.ran} task(s) on {outcome.workers} worker(s) in {outcome.seconds:,.1f} s "
              f"({outcome.failed} failed; workers busy {busy:.0%} of the time)")
    print(f"wrote {', '.join(p.name for p in outcome.tables)} to {args.out}; report: bots report {args.out} --out "
          f"{args.out}/report.html")
    return 1 if outcome.failed else 0


def cmd_report(args: argparse.Namespace) -> int:
    from .analysis import summary_table
    from .report import load_sweep, write_report

    html, csv = write_report(args.folder, args.out)
    sweep, rows = load_sweep(args.folder)
    summary = summary_table(sweep, rows)
    print(f"wrote {html} and {csv}: {len(summary)} rows")
    for _, r in summary.iterrows():
        gain = "" if r["gain_over_reference"] != r["gain_over_reference"] else f", gain {r['gain_over_reference']:+,.1f}"
        print(f"  {r['scenario']:<20} {r['design']:<24} {r['method']:<13} {r['space']:<13} "
              f"{format_number(r['study_average_return'])} ± {format_number(r['study_average_return_se'])}{gain}")
    return 0


def add_sweep_commands(sub: argparse._SubParsersAction, guarded) -> None:
    s = sub.add_parser("sweep", help="run a design x scenario x method sweep on Dask (resumable)",
                       description="Run every task of a sweep file on Dask distributed; results are written as "
                                   "each task finishes, and running the same command again resumes.")
    s.add_argument("sweep", metavar="SWEEP.toml")
    s.add_argument("--out", required=True, metavar="DIR", help="the sweep folder (results.sqlite and CSV tables)")
    where = s.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, help="local worker processes (default: one per core)")
    where.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler, e.g. tcp://host:8786")
    s.set_defaults(func=guarded(cmd_sweep))
    r = sub.add_parser("report", help="the operating-characteristics report of a sweep folder (HTML + CSV)")
    r.add_argument("folder", metavar="DIR")
    r.add_argument("--out", required=True, metavar="FILE.html")
    r.set_defaults(func=guarded(cmd_report))
