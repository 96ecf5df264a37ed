"""``bots fit`` and ``bots study fit``: fit the JITAI dynamics to a decision log or to a study's recorded rounds.

    bots fit LOG.csv [--config CONFIG.toml] [--scenario NAME|FILE] --out DIR [--fix FIELD=VALUE ...]
             [--draws 20] [--seed 0]
    bots study fit --db STUDY --out DIR [--rounds 0,1] [--fix FIELD=VALUE ...] [--draws 20] [--seed 0]
    bots study replan --db STUDY --schedules 10,10,10 15,15 [--methods bots-budget,turbo-qei] [--spaces beta,beta+sigma]
                      [--worlds 10]
    bots mrt-size [CONFIG.toml] [--scenario NAME|FILE] [--sizes 10,20,40,80] [--reps 20] [--target-power 0.8]
                  [--target-identified 0.9] [--returns REPS] [--json FILE]

The config (and scenario) give the model family - the variant and its noise kind - the episode
length and the values a parameter the data cannot pin down keeps. ``DIR`` receives
``fitted.toml``, ``draws/``, ``fit.json`` and ``report.html`` (``export.calibration``). Bad input -
a log row that disagrees with the config, an unknown field to fix, a value outside its range - is
one message per problem naming the line and column or the field and its range, exit status 2.
"""

from __future__ import annotations

import argparse
import json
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


MAX_REPS = 10_000


def _sizes(text: str) -> list[int]:
    from .calibration.mrt_size import parse_sizes

    try:
        return parse_sizes(text)
    except ValueError as exc:
        raise FitArgumentError([f"--sizes {text!r}: {exc}"]) from None


def cmd_mrt_size(args: argparse.Namespace) -> int:
    from .calibration.mrt_size import size_curve, smallest_size

    config = _config(args)
    sizes = _sizes(args.sizes)
    problems = []
    if not 2 <= args.reps <= MAX_REPS:
        problems.append(f"--reps: {args.reps} is outside 2 to {MAX_REPS}")
    for name in ("target_power", "target_identified"):
        v = getattr(args, name)
        if v is not None and not 0 < v <= 1:
            problems.append(f"--{name.replace('_', '-')}: {v:g} is outside (0, 1]")
    if args.returns is not None and not 1 <= args.returns <= MAX_REPS:
        problems.append(f"--returns: {args.returns} is outside 1 to {MAX_REPS}")
    if problems:
        raise FitArgumentError(problems)
    print(f"simulating {args.reps} MRTs of each size {sizes} over {config.schedule.episode_length} days ...", flush=True)
    out = size_curve(config, sizes, reps=args.reps, seed=args.seed)
    rows = out["sizes"]
    print(f"proximal effect of a message {out['effect']:.3g} steps (residual sd {out['residual_sd']:.3g}, "
          f"standardised {out['standardised_effect']:.3g}); MRT message probability {out['message_probability']:.2f}")
    if not out["formula_applies"]:
        print("closed-form formula: not applicable here (" + "; ".join(out["formula_not_applicable_because"]) + ")")
    print(f"{'N':>6}  {'power (sim)':>14}  {'formula':>8}  {'gain width':>11}  {'hab. inc. width':>15}  identified")
    for r in rows:
        formula = "n/a" if r.formula is None else f"{r.formula:.3f}"
        low = min(r.identified.values()) if r.identified else float("nan")
        print(f"{r.participants:>6}  {r.power:.3f} ± {r.power_se:.3f}  {formula:>8}  "
              f"{r.width.get('tailored_reward', float('nan')):>11.3g}  "
              f"{r.width.get('habituation_increment', float('nan')):>15.3g}  {low:.0%} (least)")
    returns = []
    if args.returns:
        from .simulation import returns_by_mrt_size

        def said(r: dict) -> None:
            se = "" if r["se"] is None else f" ± {r['se']:.1f}"
            print(f"  MRT {r['participants']}: study-average return {r['study_average_return']:.1f}{se} "
                  f"({args.returns} studies)")

        returns = returns_by_mrt_size(config, sizes, args.returns, workers=args.workers, on_size=said)
    best = smallest_size(rows, args.target_power, args.target_identified)
    if args.target_power is not None or args.target_identified is not None:
        print("smallest size meeting the targets: " + (str(best) if best is not None else "none of these sizes"))
    if args.json:
        doc = {k: v for k, v in out.items() if k != "sizes"} | {"sizes": [r.to_dict() for r in rows],
                                                                 "returns": returns, "smallest_meeting_targets": best,
                                                                 "seed": args.seed, "config": config.to_dict()}
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(doc, indent=1, default=str), encoding="utf-8")
        print(f"wrote {args.json}")
    return 0


def cmd_replan(args: argparse.Namespace) -> int:
    from .calibration.replan import parse_candidates, replan, study_point
    from .storage.store import StoreError

    if not 1 <= args.worlds <= 200:
        raise FitArgumentError([f"--worlds: {args.worlds} is outside 1 to 200"])
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    spaces = [x.strip() for x in (args.spaces or "").split(",") if x.strip()]
    candidates = parse_candidates(args.schedules, methods, spaces)
    try:
        point = study_point(args.db)
        panel, config = panel_from_store(args.db)
    except StoreError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    from .calibration.replan import candidate_config

    for c in candidates:
        candidate_config(point, c)  # every candidate checked before any simulation
    print(f"{point.participants_left} participants left in {point.rounds_left} round(s); fitting the "
          f"{panel.num_rows} logged days so far ...", flush=True)
    fit = fit_log(panel, config.dynamics, parse_fixed(args.fix), seed=args.seed)
    worlds = [fit.dynamics] + fit.draws(args.worlds - 1)
    print(f"simulating {len(candidates)} candidate(s) and TS(Update) in {len(worlds)} world(s) (the fitted world and "
          f"{len(worlds) - 1} draws) ...", flush=True)
    results = replan(point, candidates, worlds)
    print(f"{'candidate':<58}  {'remaining return':>22}  {'gain over TS(Update)':>24}")
    for r in sorted(results, key=lambda r: -r.returns.mean()):
        d = r.to_dict()
        a, g = d["remaining_return"], d["gain_over_ts_update"]
        print(f"{r.candidate.label:<58}  {a['mean']:8.1f} [{a['lo95']:6.1f}, {a['hi95']:6.1f}]  "
              f"{g['mean']:+8.1f} [{g['lo95']:+6.1f}, {g['hi95']:+6.1f}]")
    print("(mean over the worlds and the range of 95% of them; nothing was written to the study)")
    if args.json:
        doc = {"study": Path(args.db).name, "participants_left": point.participants_left, "worlds": len(worlds),
               "seed": args.seed, "candidates": [r.to_dict() for r in results],
               "fitted_world": fit.dynamics.model_dump(mode="json")}
        Path(args.json).write_text(json.dumps(doc, indent=1), encoding="utf-8")
        print(f"wrote {args.json}")
    return 0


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
    r = study.add_parser("replan", help="compare remaining schedules and methods by simulation in the worlds the "
                         "study's data allow (writes nothing to the study)",
                         description="re-plan between rounds: fit the recorded rounds, then simulate each candidate's "
                                     "remaining rounds in the fitted world and its draws")
    r.add_argument("--db", required=True, metavar="FILE", help="the study store (SQLite file)")
    r.add_argument("--schedules", nargs="+", required=True, metavar="SIZES",
                   help="remaining schedules, each the sizes of the rounds still to come, e.g. 10,10,10 15,15")
    r.add_argument("--methods", default="bots-budget", help="methods to compare, comma-separated (default bots-budget)")
    r.add_argument("--spaces", help="parameter spaces to compare, comma-separated, e.g. beta,beta+sigma (default: the "
                                    "study's; another space only right after the MRT)")
    r.add_argument("--worlds", type=int, default=10, help="the fitted world and worlds-1 draws (default 10)")
    r.add_argument("--fix", action="append", metavar="FIELD=VALUE", help="hold a parameter of the fit at a value")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--json", metavar="FILE", help="write the comparison as JSON")
    r.set_defaults(func=guard(cmd_replan))
    m = sub.add_parser("mrt-size", help="how big the MRT must be: fit precision, the power of its primary analysis "
                       "and the study's return by MRT size")
    m.add_argument("config", metavar="CONFIG.toml", nargs="?", default=None, help="study config (default: built-in)")
    m.add_argument("--scenario", metavar="NAME|FILE", help="a scenario laid over the config first (e.g. a fitted.toml)")
    m.add_argument("--sizes", default="10,20,40,80", help="MRT sizes to compare (default 10,20,40,80)")
    m.add_argument("--reps", type=int, default=20, help="simulated MRTs per size (default 20)")
    m.add_argument("--target-power", type=float, help="the power the MRT's proximal-effect test must reach")
    m.add_argument("--target-identified", type=float,
                   help="the share of MRTs that must identify every parameter")
    m.add_argument("--returns", type=int, metavar="REPS", help="also simulate REPS whole studies per size")
    m.add_argument("--workers", type=int, default=None, help="worker processes for --returns")
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--json", metavar="FILE", help="write the curves as JSON")
    m.set_defaults(func=guard(cmd_mrt_size))
