"""``bots fit`` and ``bots study fit``: fit the JITAI dynamics to a decision log or to a study's recorded rounds.

    bots fit LOG.csv [--config CONFIG.toml] [--scenario NAME|FILE] --out DIR [--fix FIELD=VALUE ...]
             [--draws 20] [--seed 0]
    bots study fit --db STUDY --out DIR [--rounds 0,1] [--fix FIELD=VALUE ...] [--draws 20] [--seed 0]

The config (and scenario) give the model family - the variant and its noise kind - the episode
length and the values a parameter the data cannot pin down keeps. ``DIR`` receives
``fitted.toml``, ``draws/``, ``fit.json`` and ``report.html`` (``export.calibration``). Bad input -
a log row that disagrees with the config, an unknown field to fix, a value outside its range - is
one message per problem naming the line and column or the field and its range, exit status 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .calibration.checks import posterior_predictive, verdict
from .calibration.data import LogInputError, panel_from_store, read_log
from .calibration.fit import fit_log
from .calibration.model import BY_NAME
from .config import ConfigError, StudyConfig, load_config
from .export.calibration import write_fit
from .storage.ingest import MAX_FILE_BYTES

MAX_DRAWS = 1000


class FitArgumentError(ConfigError):
    heading = "invalid argument"


def parse_fixed(items: list[str] | None) -> dict[str, float]:
    """``["generic_reward=50", ...]`` as a dict; one problem per bad item naming the allowed fields and range."""
    out: dict[str, float] = {}
    problems = []
    for item in items or []:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or name not in BY_NAME:
            problems.append(f"--fix {item!r}: give FIELD=VALUE with FIELD one of {', '.join(BY_NAME)}")
            continue
        p = BY_NAME[name]
        try:
            value = float(text)
        except ValueError:
            problems.append(f"--fix {name}: {text!r} is not a number")
            continue
        if not p.low <= value <= p.high:
            problems.append(f"--fix {name}: {value:g} is outside its range {p.low:g} to {p.high:g}")
            continue
        out[name] = value
    if problems:
        raise FitArgumentError(problems)
    return out


def _config(args: argparse.Namespace) -> StudyConfig:
    cfg = load_config(args.config)
    if args.scenario:
        from .sweeps.scenarios import load_scenario

        cfg = load_scenario(args.scenario).apply(cfg)
    return cfg


def _run(panel, config: StudyConfig, args: argparse.Namespace, warnings: list[str]) -> int:
    if not 0 <= args.draws <= MAX_DRAWS:
        raise FitArgumentError([f"--draws: {args.draws} is outside 0 to {MAX_DRAWS}"])
    fixed = parse_fixed(args.fix)
    for w in warnings:
        print(f"warning: {w}")
    print(f"fitting {panel.n} participants, {panel.num_rows} logged days ({config.dynamics.variant} variant) ...",
          flush=True)
    fit = fit_log(panel, config.dynamics, fixed, seed=args.seed)
    checks = posterior_predictive(fit)
    paths = write_fit(args.out, fit, checks, config, draws=args.draws)
    width = max(len(n) for n in fit.estimates)
    for name, e in fit.estimates.items():
        state = "fixed" if e.fixed else ("identified" if e.identified else "NOT identified")
        print(f"  {name:<{width}}  {e.estimate:10.4g}  [{e.lo95:.4g}, {e.hi95:.4g}]  {state}")
    for note in fit.notes:
        print(f"note: {note}")
    print(f"checks: {verdict(checks)} ({', '.join(f'{c.name} p={c.p_value:.3f}' for c in checks.values())})")
    print(f"wrote {', '.join(p.name for p in paths.values())} to {Path(args.out)}")
    return 0


def cmd_fit(args: argparse.Namespace) -> int:
    config = _config(args)
    path = Path(args.log)
    if path.is_file() and path.stat().st_size > MAX_FILE_BYTES:
        raise LogInputError([f"{path.name}: {path.stat().st_size} bytes; a decision log is at most {MAX_FILE_BYTES}"])
    panel, warnings = read_log(path.read_bytes(), config, name=path.name)
    return _run(panel, config, args, warnings)


def cmd_study_fit(args: argparse.Namespace) -> int:
    rounds = None
    if args.rounds:
        try:
            rounds = [int(x) for x in args.rounds.split(",") if x.strip()]
        except ValueError:
            raise FitArgumentError([f"--rounds {args.rounds!r}: give round numbers separated by commas, e.g. 0,1"]) \
                from None
    from .storage.store import StoreError

    try:
        panel, config = panel_from_store(args.db, rounds)
    except StoreError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return _run(panel, config, args, [])


def _options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, metavar="DIR", help="folder for fitted.toml, draws/, fit.json, report.html")
    p.add_argument("--fix", action="append", metavar="FIELD=VALUE",
                   help=f"hold a parameter at a value (repeatable); fields: {', '.join(BY_NAME)}")
    p.add_argument("--draws", type=int, default=20, help="scenario files drawn from the fit's uncertainty (default 20)")
    p.add_argument("--seed", type=int, default=0, help="seed of the draws and the checks' replays (default 0)")


def add_fit_commands(sub: argparse._SubParsersAction, study: argparse._SubParsersAction, guard) -> None:
    """Register ``bots fit`` on the ``bots`` subparsers and ``bots study fit`` on the study's."""
    f = sub.add_parser("fit", help="fit the JITAI dynamics to a decision log: estimates, intervals, checks, a scenario",
                       description=__doc__.split("\n")[0])
    f.add_argument("log", metavar="LOG.csv", help="decision log: participant, day, C, action, reward "
                   "[, probability, disengaged]; other columns (H, D among them) are ignored")
    f.add_argument("--config", metavar="CONFIG.toml", help="the study config (model family, episode length; "
                   "default: the built-in default study)")
    f.add_argument("--scenario", metavar="NAME|FILE", help="a scenario laid over the config first")
    _options(f)
    f.set_defaults(func=guard(cmd_fit))
    s = study.add_parser("fit", help="fit the JITAI dynamics to the study's recorded rounds",
                         description="fit the JITAI dynamics to the study's recorded rounds")
    s.add_argument("--db", required=True, metavar="FILE", help="the study store (SQLite file)")
    s.add_argument("--rounds", help="rounds to fit, e.g. 0 or 0,1 (default: every recorded round)")
    _options(s)
    s.set_defaults(func=guard(cmd_study_fit))
