"""The ``bots`` command line: a thin layer over the engine.

    bots run [CONFIG.toml] [--method M] [--space S] [--schedule R14B10] [--reps N] [--seed S] [--out DIR]
    bots run --method dqn --episodes 1500 --sequential     # no participant budget: 1500 episodes, one per round
    bots simulate [CONFIG.toml] --actions 0,2,3,... [--seed S] [--json]
    bots mdp {1,2,3} [--episodes N] [--reps K] [--json FILE]   # toy MDPs: TS, BOTS, Q-learning vs optimal
    bots oracle [CONFIG.toml]
    bots validate CONFIG.toml [--scenario NAME|FILE]   # --scenario on run/validate/oracle/plan too
    bots sweep SWEEP.toml --out DIR [--workers N | --scheduler ADDRESS]
    bots report DIR --out report.html
    bots plan [CONFIG.toml] [--out plan.csv]          # without --out: the CSV on stdout

CONFIG is a study TOML file (see ``presets/``); without it the built-in default study is used.
Invalid input prints one line per problem and exits with status 2.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, cast

from .config import SPACES, ConfigError, StudyConfig, episodes_schedule, load_config
from .methods import METHOD_NAMES, methods_help

if TYPE_CHECKING:
    from .study.class_ceiling import ClassCeiling


class ArgumentError(ConfigError):
    """A command-line argument that cannot be used (not a config problem); ``problems`` names each one."""


def _config_with_overrides(args: argparse.Namespace) -> StudyConfig:
    cfg = load_config(getattr(args, "config", None))
    if getattr(args, "scenario", None):
        from .sweeps.scenarios import load_scenario

        cfg = load_scenario(args.scenario).apply(cfg)
    over: dict = {}
    if getattr(args, "method", None):
        over.setdefault("optimiser", {})["method"] = args.method
    if getattr(args, "space", None):
        over.setdefault("policy", {})["space"] = args.space
    if getattr(args, "schedule", None):
        over.setdefault("schedule", {})["batch_sizes"] = args.schedule
    if getattr(args, "episodes", None) is not None:
        if getattr(args, "schedule", None):
            raise ArgumentError(["--episodes and --schedule: give one or the other, not both"])
        batch = 1 if args.sequential or args.batch is None else args.batch
        over.setdefault("schedule", {}).update(episodes_schedule(args.episodes, batch, cfg.schedule.mrt_size))
    elif getattr(args, "sequential", False) or getattr(args, "batch", None) is not None:
        raise ArgumentError(["--sequential / --batch: only with --episodes N (an unlimited-budget run)"])
    if getattr(args, "reps", None) is not None:
        over["repetitions"] = args.reps
    if getattr(args, "seed", None) is not None:
        over["seed"] = args.seed
    return cfg.with_overrides(**over) if over else cfg


def _check_workers(args: argparse.Namespace) -> None:
    if getattr(args, "workers", None) is not None and args.workers < 1:
        raise ArgumentError([f"--workers: must be 1 or more, got {args.workers} (the default is one per core)"])


def _check_verdict_args(args: argparse.Namespace) -> None:
    import math

    problems = []
    if not (math.isfinite(args.margin) and 0.0 <= args.margin <= 1e9):
        problems.append(f"--margin {args.margin}: give a gain in return units from 0 to 1e9 (0: any gain)")
    if args.half_width is not None and not (math.isfinite(args.half_width) and 0.0 < args.half_width <= 1e9):
        problems.append(f"--half-width {args.half_width}: give a half-width in return units above 0 and at most 1e9")
    if problems:
        raise ArgumentError(problems)


def cmd_run(args: argparse.Namespace) -> int:
    _check_workers(args)
    _check_verdict_args(args)
    from .export.tables import write_outputs
    from .numerics import use_engine_threads_in_process
    from .simulation.parallel import run_repetitions
    from .study.summary import summarise

    use_engine_threads_in_process()  # small GP algebra: one thread is faster and leaves cores to the workers
    cfg = _config_with_overrides(args)
    reps = cfg.repetitions
    print(f"running {cfg.name}: method {cfg.optimiser.method}, space {cfg.policy.space}, schedule "
          f"{cfg.schedule.label} ({cfg.schedule.total_participants} participants), {reps} repetition(s)", flush=True)
    t0 = time.perf_counter()

    def progress(res):
        print(f"  rep {res.repetition}: study-average return {res.metrics['study_average_return']:.1f} "
              f"({res.wall_seconds:.1f} s)", flush=True)

    results = run_repetitions(cfg, reps, workers=args.workers, on_done=progress)
    summary = summarise(cfg, results, time.perf_counter() - t0)
    if args.ceiling and args.episodes is None:
        from .simulation.cache import cached_class_ceiling

        print("estimating the class ceiling (cached after the first time) ...", flush=True)
        c = cast("ClassCeiling", cached_class_ceiling(cfg))  # computed when not cached: never None
        bound = c.study_bound(cfg.schedule)
        summary.extra["class_ceiling"] = {**c.to_dict(), "study_bound": bound,
                                          "share_of_bound": summary.study_average_return.mean / bound}
    rows = summary.table_rows()
    width = max(len(k) for k, _ in rows)
    print("\n".join(f"{k:<{width}}  {v}" for k, v in rows))
    versus = None if args.versus == "none" else args.versus
    if versus is not None and versus != cfg.optimiser.method and args.episodes is None:
        from .export.verdict import paired_verdict
        from .methods import get_method

        print(f"running {get_method(versus).label} at the same {reps} repetition(s) for the paired verdict "
              f"(--versus none skips it) ...", flush=True)
        ref = run_repetitions(cfg.with_overrides(optimiser={"method": versus}), reps, workers=args.workers)
        v = paired_verdict(get_method(cfg.optimiser.method).label,
                           [r.metrics["study_average_return"] for r in results], get_method(versus).label,
                           [r.metrics["study_average_return"] for r in ref], args.margin, args.half_width)
        print(f"verdict: {v.headline()}")
        warning = v.warning()
        if warning:
            print(f"warning: {warning}", file=sys.stderr)
        summary.extra["verdict"] = v.to_dict()
    if args.out:
        import shlex

        from .export.protocol import design_summary, manifest

        paths = write_outputs(cfg, results, summary, args.out)
        command = shlex.join(["bots", "run", str(Path(args.out) / "config.toml"), "--reps", str(reps), "--seed",
                              str(cfg.seed), "--versus", args.versus, "--margin", f"{args.margin:g}"])
        verdict = None
        if "verdict" in summary.extra:
            from .export.verdict import Verdict

            vd = summary.extra["verdict"]
            verdict = Verdict(vd["design"], vd["reference"], tuple(vd["differences"]), vd["reference_mean"],
                              vd["margin"], args.half_width)
        protocol = Path(args.out) / "protocol.md"
        protocol.write_text(design_summary(cfg, summary, verdict, command), encoding="utf-8")
        man = Path(args.out) / "manifest.json"
        man.write_text(json.dumps(manifest(cfg, reps, command, {"verdict": summary.extra.get("verdict")}), indent=1),
                       encoding="utf-8")
        print(f"wrote {', '.join(p.name for p in [*paths, protocol, man])} to {args.out}")
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    from .environment.jitai import simulate_fixed_actions

    cfg = _config_with_overrides(args)
    cells = [a for a in args.actions.replace(" ", "").split(",") if a != ""]
    if not cells:
        raise ArgumentError(["--actions: give one action per day, comma-separated, e.g. --actions 3,3,0,1"])
    bad = [f"{c!r} (day {t})" for t, c in enumerate(cells) if not (c.isascii() and c.isdigit() and int(c) <= 3)]
    if bad:
        raise ArgumentError([f"--actions: {', '.join(bad[:5])}{' ...' if len(bad) > 5 else ''} "
                             f"{'is not an action' if len(bad) == 1 else 'are not actions'}; each day's action is "
                             "0 (no message), 1 (generic), 2 (tailored to context 0) or 3 (tailored to context 1)"])
    actions = [int(c) for c in cells]
    actions = actions[: cfg.schedule.episode_length]  # the episode ends after episode_length days
    rows = simulate_fixed_actions(cfg.dynamics, actions, seed=cfg.seed if args.seed is None else args.seed)
    if args.json:
        print(json.dumps({"days": rows, "return": sum(r["reward"] for r in rows),
                          "terminated": rows[-1]["disengaged"], "days_in_study": len(rows)}, indent=2))
        return 0
    print(f"{'day':>4} {'act':>3} {'c':>2} {'p1':>6} {'h':>6} {'d':>6} {'h_after':>8} {'d_after':>8} {'reward':>9}")
    for r in rows:
        print(f"{r['day']:>4} {r['action']:>3} {r['context']:>2} {r['p1']:>6.3f} {r['habituation']:>6.3f} "
              f"{r['disengagement']:>6.3f} {r['habituation_after']:>8.3f} {r['disengagement_after']:>8.3f} "
              f"{r['reward']:>9.3f}{'  disengaged: episode ends' if r['disengaged'] else ''}")
    total = sum(r["reward"] for r in rows)
    end = "terminated (disengaged)" if rows[-1]["disengaged"] else f"completed {len(rows)} days"
    print(f"return {total:.3f}; {end}")
    return 0


def cmd_oracle(args: argparse.Namespace) -> int:
    from .environment.ceiling import ceiling
    from .environment.oracle import oracle

    cfg = _config_with_overrides(args)
    res = oracle(cfg.dynamics, cfg.schedule.episode_length)
    if res.optimal_return is None:
        est = ceiling(cfg.dynamics, cfg.schedule.episode_length, seed=cfg.seed)
        print(f"optimal return: no exact value ({res.reason}); ceiling estimate {est.value:,.1f} ± {est.se:,.1f} "
              f"[{est.method}]")
        return 0
    print(f"optimal return: {res.optimal_return:.3f}  [{res.reason}]")
    print(f"best fixed habituation-threshold policy: {res.threshold_policy_return:.3f} "
          f"(message iff h < {res.best_threshold:.3f})")
    return 0


def cmd_ceiling(args: argparse.Namespace) -> int:
    from .simulation.cache import cached_class_ceiling
    from .study.class_ceiling import QUICK, CeilingSettings

    cfg = _config_with_overrides(args)
    if args.draws is not None and args.draws < 1:
        raise ArgumentError([f"--draws: must be 1 or more, got {args.draws}"])
    settings = QUICK if args.quick else CeilingSettings()
    if args.draws is not None:
        from dataclasses import replace

        settings = replace(settings, mrt_draws=args.draws)
    print(f"class ceiling of {cfg.name}: space {cfg.policy.space}, MRT {cfg.schedule.mrt_size}, Sobol "
          f"{cfg.schedule.sobol_size}, {cfg.schedule.episode_length}-day episodes, {settings.mrt_draws} MRT draw(s)",
          flush=True)
    res = cast("ClassCeiling", cached_class_ceiling(cfg, settings))  # computed when not cached: never None
    values = ", ".join(f"{k} = {v:.4g}" for k, v in res.values.items())
    print(f"best parameters (first MRT draw): {values}")
    print("per MRT draw: " + ", ".join(f"{v:,.1f}" for v in res.per_draw) + f"  ({res.evaluations:,} simulated "
          "participant-episodes)")
    print(f"MRT round mean return {res.mrt_mean:,.1f}, Sobol round {res.sobol_mean:,.1f}: all-participant average "
          f"bounded near {res.study_bound(cfg.schedule):,.1f} for schedule {cfg.schedule.label}")
    print(f"class ceiling: {res.value:.1f} ± {res.se:.1f}")
    return 0


def cmd_mdp(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from .baselines.q_learning import QLearningConfig
    from .numerics import use_engine_threads_in_process
    from .simulation.toy_mdp_demo import METHOD_NAMES as TOY_METHODS
    from .simulation.toy_mdp_demo import ToyDemoSettings, toy_mdp_demo

    use_engine_threads_in_process()
    _check_workers(args)
    q = QLearningConfig() if args.q_epsilon_decay is None else replace(QLearningConfig(), epsilon_decay_rate=args.q_epsilon_decay)
    settings = ToyDemoSettings(episodes=args.episodes, repetitions=args.reps, seed=args.seed, q_learning=q)
    print(f"toy MDP {args.mdp}: {settings.episodes} episodes x {settings.repetitions} repetition(s); score = mean return "
          "over the last 20% of episodes of the policy learned so far", flush=True)
    summary = toy_mdp_demo(args.mdp, settings, workers=args.workers).summary()
    labels = {"ts": "TS (posterior carried over)", "bots": "BOTS (TuRBO, recommended bias)",
              "q_learning": "Q-learning (greedy policy)"}
    print(f"{'method':<32} {'score':>16} {'% of optimal':>13} {'episodes run':>14}")
    for name in TOY_METHODS:
        m = summary["methods"][name]
        print(f"{labels[name]:<32} {m['mean']:>8.1f} ± {m['se']:<5.1f} {100 * m['fraction_of_optimal']:>12.1f}% "
              f"{m['as_run_mean']:>14.1f}")
    print(f"{'optimal return':<32} {summary['optimal']:>8.1f}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(summary, indent=2), encoding="utf-8")
        print(f"wrote {args.json}")
    return 0


def cmd_validate(args: argparse.Namespace) -> int:
    cfg = _config_with_overrides(args)
    print(f"# valid: {cfg.schedule.label}, {cfg.schedule.total_participants} participants, "
          f"{cfg.schedule.num_rounds} rounds")
    print(cfg.to_toml(), end="")
    return 0


def cmd_plan(args: argparse.Namespace) -> int:
    from .export.tables import schedule_warnings, study_plan

    cfg = _config_with_overrides(args)
    plan = study_plan(cfg)
    days = cfg.schedule.duration_days
    for warning in schedule_warnings(cfg):
        print(f"warning: {warning}", file=sys.stderr)
    span = f"study runs {plan['cohort_start'].min()} to {plan['cohort_end'].max()} ({days} days)"
    if args.out in (None, "-"):  # the CSV on stdout, the summary line on stderr (so the CSV can be piped)
        plan.to_csv(sys.stdout, index=False)
        print(f"{len(plan)} participant slots in {cfg.schedule.num_rounds} rounds; {span}", file=sys.stderr)
        return 0
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    plan.to_csv(out, index=False)
    print(f"wrote {len(plan)} participant slots in {cfg.schedule.num_rounds} rounds to {out}; {span}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="bots", description="BOTS study designer: simulate and plan adaptive-intervention studies")
    sub = p.add_subparsers(dest="command", required=True)

    def with_config(sp, required=False):
        if required:
            sp.add_argument("config", metavar="CONFIG.toml")
        else:
            sp.add_argument("config", metavar="CONFIG.toml", nargs="?", default=None,
                            help="study config (default: the built-in default study)")
        sp.add_argument("--scenario", metavar="NAME|FILE",
                        help="a dynamics scenario laid over the config (a name in presets/scenarios/ or a TOML file)")

    r = sub.add_parser("run", help="simulate whole studies and write their results")
    with_config(r)
    r.add_argument("--method", choices=METHOD_NAMES, metavar="METHOD", help=f"one of: {methods_help()}")
    r.add_argument("--space", choices=SPACES)
    r.add_argument("--schedule", help="e.g. R14B10: rounds in all (MRT and Sobol included) and BO batch size")
    r.add_argument("--episodes", type=int, help="unlimited-budget run: this many episodes instead of the schedule")
    r.add_argument("--sequential", action="store_true", help="with --episodes: one episode per round (the default)")
    r.add_argument("--batch", type=int, help="with --episodes: participants per round instead of 1")
    r.add_argument("--reps", type=int, help="repetitions (>= 1)")
    r.add_argument("--seed", type=int, help="seed (>= 0)")
    r.add_argument("--workers", type=int, default=None,
                   help="worker processes (default: one per core; never more than the cores or the repetitions)")
    r.add_argument("--out", help="directory for summary.json and the CSV files")
    r.add_argument("--versus", default="ts-update", choices=[*METHOD_NAMES, "none"], metavar="METHOD",
                   help="the method the verdict pairs with at the same repetitions (default ts-update; none: skip)")
    r.add_argument("--margin", type=float, default=0.0,
                   help="the gain that matters, in return units: the verdict reports P(gain > margin) (default 0)")
    r.add_argument("--half-width", type=float, default=None,
                   help="the 95%% interval half-width a decision needs (default: 2%% of the reference's mean return)")
    r.add_argument("--ceiling", action="store_true",
                   help="also estimate the class ceiling (bots ceiling) and put it in the table and summary.json")
    r.set_defaults(func=cmd_run)

    s = sub.add_parser("simulate", help="one participant under a fixed action sequence")
    with_config(s)
    s.add_argument("--actions", required=True, help="comma-separated actions 0..3, one per day")
    s.add_argument("--seed", type=int)
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_simulate)

    o = sub.add_parser("oracle", help="the optimal return of the dynamics (and the best threshold policy)")
    with_config(o)
    o.set_defaults(func=cmd_oracle)

    c = sub.add_parser("ceiling", help="the class ceiling: the best return the xTS parameter space reaches from the "
                                       "MRT prior (estimate ± standard error on the last line)")
    with_config(c)
    c.add_argument("--quick", action="store_true", help="a coarse estimate in seconds (wide error), for previews")
    c.add_argument("--draws", type=int, help="simulated MRTs to average over (default 2)")
    c.set_defaults(func=cmd_ceiling)

    m = sub.add_parser("mdp", help="toy-MDP demonstration: TS, BOTS and Q-learning against the optimum (docs/method.md §7)")
    m.add_argument("mdp", type=int, choices=(1, 2, 3))
    m.add_argument("--episodes", type=int, default=100, help="episodes per method and repetition (5..100000)")
    m.add_argument("--reps", type=int, default=5, help="repetitions (1..1000)")
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--workers", type=int, default=None, help="worker processes (default: one per core)")
    m.add_argument("--q-epsilon-decay", type=float, default=None,
                   help="Q-learning epsilon decay rate per episode (default 0.02; the paper's 0.1 is also possible)")
    m.add_argument("--json", metavar="FILE", help="write the summary as JSON")
    m.set_defaults(func=cmd_mdp)

    v = sub.add_parser("validate", help="validate a config and print it resolved")
    with_config(v, required=True)
    v.set_defaults(func=cmd_validate)

    pl = sub.add_parser("plan", help="write the study plan: one row per participant slot")
    with_config(pl)
    pl.add_argument("--schedule", help="e.g. R14B10 (overrides the config's schedule)")
    pl.add_argument("--out", help="CSV file to write (default, or '-': print the CSV)")
    pl.set_defaults(func=cmd_plan)
    from .fit_cli import add_fit_commands
    from .storage.cli import add_study_commands
    from .sweeps.cli import add_sweep_commands

    study = add_study_commands(sub)
    add_sweep_commands(sub, _guard)
    add_fit_commands(sub, study, _guard)
    return p


def _guard(fn):
    """Files that cannot be read or written become one message and exit status 2 (a ConfigError is caught in main)."""

    def run(args: argparse.Namespace) -> int:
        try:
            return fn(args)
        except OSError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2

    run.__name__ = fn.__name__
    return run


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        heading = "invalid argument" if isinstance(exc, ArgumentError) else getattr(exc, "heading",
                                                                                     "invalid configuration")
        print(f"error: {heading}", file=sys.stderr)
        for problem in exc.problems:
            print(f"  - {problem}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # the output went to a pipe that closed early (`bots validate x.toml | head`): not an error
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so that Python's own flush at exit does not fail again
        return 0


if __name__ == "__main__":
    sys.exit(main())
