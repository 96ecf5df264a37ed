"""The dashboard's background jobs: a simulated study (Design & simulate), a comparison (Compare), the toy MDPs.

Each is a :class:`app.jobs.Job`: its ``work`` runs in one of the server's worker processes
(:mod:`app.workers`), keeps every finished round (or combination, or repetition) as it goes - the
server's copy receives them - and stops between units when asked. The pages only read these
objects. No streamlit import: the engine calls happen here, in plain Python.
"""

from __future__ import annotations

import functools
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from app.jobs import Job
from bots_engine.config import DynamicsConfig, StudyConfig
from bots_engine.environment.oracle import optimal_return
from bots_engine.simulation import SteppedStudy, returns_by_mrt_size, run_study
from bots_engine.simulation.cache import CacheEntryWarning, cached_summary, load_cached_summary
from bots_engine.simulation.toy_mdp_demo import ToyDemoSettings, toy_mdp_demo
from bots_engine.study.results import finish_study
from bots_engine.study.summary import StudySummary, summarise


@functools.lru_cache(maxsize=64)
def _ceiling(dynamics_json: str, episode_length: int) -> float | None:
    return optimal_return(DynamicsConfig.model_validate_json(dynamics_json), episode_length)


def optimal_for(config: StudyConfig) -> float | None:
    """The exact optimum of the design's dynamics (None where the engine defines none)."""
    return _ceiling(config.dynamics.model_dump_json(), config.schedule.episode_length)


@functools.lru_cache(maxsize=64)
def _baseline_average(config_json: str, method: str) -> float:
    cfg = StudyConfig.from_json(config_json).with_overrides(optimiser={"method": method})
    return float(run_study(cfg, 0).metrics["study_average_return"])


def baseline_levels(config: StudyConfig) -> dict[str, float]:
    """Study-average return of repetition 0 of the same design run with TS(Fixed) and TS(Update)."""
    payload = config.to_json()
    return {"TS(Fixed) study average": _baseline_average(payload, "ts-fixed"),
            "TS(Update) study average": _baseline_average(payload, "ts-update")}


# ----------------------------------------------------------------------------- how long a study takes here
_PACE: list[float] = []  # measured / estimated seconds of the studies this server has run, the latest last


STUDY_OVERHEAD_S = 0.2  # a simulated study's fixed cost (setup, scoring) in the model below


def round_seconds_model(config: StudyConfig) -> list[float]:
    """A rough model of each round's seconds in one simulated study on a 2-core machine of this class (one thread).

    Fitted by eye to the benchmark figures (``benchmarks/results``): about 0.9 ms per participant-day
    of simulation; a BO round 0.09 s plus 5.5 ms per proposed point (more for more parameters); a
    deep-RL round 0.05-0.09 s of learning; a TS round 6 ms.
    """
    from bots_engine.methods import get_method

    s = config.schedule
    spec = get_method(config.optimiser.method)
    sizes = list(s.round_sizes)  # every round: the MRT, the Sobol round, then the BO rounds (``batch_sizes``)
    simulate = [0.0009 * b * s.episode_length / 50 for b in sizes]
    if spec.family == "bots":  # the MRT and Sobol rounds fit no GP
        dims = {"beta": 1.0, "beta+sigma": 1.1, "beta+sigma_a": 1.25}[config.policy.space]
        learn = [0.0] * (len(sizes) - len(s.batch_sizes)) + [dims * (0.09 + 0.0055 * b) for b in s.batch_sizes]
    elif spec.family == "rl":
        learn = [{"reinforce": 0.005, "ppo": 0.06, "dqn": 0.08}.get(spec.name, 0.08)] * s.num_rounds
    else:
        learn = [0.006] * s.num_rounds
    return [a + b for a, b in zip(simulate, learn)]


def study_seconds_model(config: StudyConfig) -> float:
    """The model's seconds for one simulated study: its rounds (:func:`round_seconds_model`) and the fixed overhead."""
    return STUDY_OVERHEAD_S + sum(round_seconds_model(config))


def estimate_seconds(config: StudyConfig, repetitions: int | None = None) -> float:
    """Seconds for ``repetitions`` (default: the config's) studies, the model scaled by this server's measured pace."""
    pace = float(np.median(_PACE[-20:])) if _PACE else 1.0
    reps = config.repetitions if repetitions is None else repetitions
    return study_seconds_model(config) * reps * pace


REFERENCE = "ts-update"  # the verdict's comparator on Design & simulate: run at every repetition, paired


def _with_method(config: StudyConfig, method: str) -> StudyConfig:
    return config.with_overrides(optimiser={"method": method})


def design_run_costs(config: StudyConfig) -> list[float]:
    """Model seconds of each step of a :class:`DesignRun`: the rounds of repetition 0 (the study's overhead spread over
    them; the last one with the TS baselines), then each further repetition with its paired TS(Update) study."""
    rounds = round_seconds_model(config)
    per_round = [c + STUDY_OVERHEAD_S / len(rounds) for c in rounds]
    paired = 0.0 if config.optimiser.method == REFERENCE else study_seconds_model(_with_method(config, REFERENCE))
    per_round[-1] += study_seconds_model(_with_method(config, "ts-fixed")) + study_seconds_model(
        _with_method(config, REFERENCE))
    return per_round + [study_seconds_model(config) + paired] * max(0, config.repetitions - 1)


def design_run_seconds(config: StudyConfig) -> float:
    """Seconds for a whole Design & simulate run here: every repetition and the TS runs it is compared with."""
    pace = float(np.median(_PACE[-20:])) if _PACE else 1.0
    return sum(design_run_costs(config)) * pace


def pace_measured() -> bool:
    """Whether this server has measured its pace on a study it ran (else the estimates use the model as it is)."""
    return bool(_PACE)


def record_pace(config: StudyConfig, seconds_per_study: float) -> None:
    """Learn how fast this server is from a study it has just run."""
    if seconds_per_study > 0:
        _PACE.append(seconds_per_study / study_seconds_model(config))
        del _PACE[:-50]


@dataclass
class DesignRun(Job):
    """A simulated study: repetition 0 round by round, then the other repetitions, then the reference lines.

    Rounds are numbered 0..R-1 everywhere (round 0 is the MRT); ``rounds_done`` counts the finished
    ones, so the last finished round is ``rounds_done - 1``. The study itself (a
    :class:`~bots_engine.simulation.SteppedStudy`) lives in the worker; this object receives its
    finished rounds (``rounds``), then the result, the final GP, the interval and the references.
    """

    published = ("rounds", "result", "rep_results", "summary", "references", "optimal", "final_gp", "interval",
                 "seconds", "reference_returns")
    transient = ("downloads", "_costs")  # the pages' figures and CSV bytes: made again when the job is read back

    kind: str = "design"
    config: StudyConfig | None = None
    reps: int = 1
    rounds: list = field(default_factory=list)  # RoundResult of repetition 0, as they finish
    result: object | None = None  # StudyResult of repetition 0 once it has finished
    seconds: float = 0.0  # repetition 0's compute time so far (StudyResult.wall_seconds)
    rep_results: list = field(default_factory=list)  # StudyResult of repetitions 1..reps-1
    summary: StudySummary | None = None
    references: dict = field(default_factory=dict)  # label -> study-average return of the TS baselines
    reference_returns: list = field(default_factory=list)  # TS(Update)'s study average at repetition 0, 1, ... (paired)
    optimal: float | None = None
    final_gp: object | None = None
    interval: object | None = None  # ReturnInterval of the first repetition's recommendation
    downloads: dict = field(default_factory=dict)  # CSV bytes of the result tables, keyed by name and progress
    _costs: list | None = field(default=None, repr=False)  # design_run_costs(config), once (eta_seconds)

    def __post_init__(self) -> None:
        super().__post_init__()
        self.reps = int(self.config.repetitions)
        self.total = self.num_rounds + max(0, self.reps - 1)

    @property
    def rounds_done(self) -> int:
        return len(self.rounds)

    @property
    def num_rounds(self) -> int:
        return self.config.schedule.num_rounds

    def work(self) -> None:
        stepper = SteppedStudy(self.config, 0)
        n = self.num_rounds
        while not stepper.done:
            self.checkpoint()
            self.detail = f"round {len(stepper.rounds)} of rounds 0-{n - 1}"
            self.rounds.append(stepper.step())
            self.seconds = stepper.seconds
            self.done = self.rounds_done
        self.checkpoint()
        self.detail = "scoring the recommended parameters on fresh participants and running the TS baselines"
        result = stepper.finish()
        self.final_gp = stepper.final_gp()
        if stepper.study is not None and result.recommendation is not None:
            self.interval = stepper.study.recommendation_interval(result.recommendation)
        self.references = baseline_levels(self.config)
        paired = self.config.optimiser.method != REFERENCE
        if paired:
            self.reference_returns.append(self.references["TS(Update) study average"])
        self.optimal = optimal_for(self.config)
        self.seconds, self.result = result.wall_seconds, result
        reference = _with_method(self.config, REFERENCE)
        for r in range(1, self.reps):
            self.checkpoint()
            self.detail = f"repetition {r + 1} of {self.reps} and its TS(Update) pair (repetition 1 ran round by round)"
            res = run_study(self.config, r)
            if paired:  # the same repetition: the same MRT cohort and random streams (common random numbers)
                self.reference_returns.append(float(run_study(reference, r).metrics["study_average_return"]))
            self.rep_results.append(res)
            self.done = n + len(self.rep_results)
        if self.reps > 1:
            self.summary = summarise(self.config, [result, *self.rep_results], self.elapsed)

    def eta_seconds(self) -> float | None:
        """Seconds left: the model's cost of the steps left, scaled by how the finished steps compared with it."""
        if not self.running or self.done <= 0:
            return None
        if self._costs is None:  # asked every second while the page shows progress: computed once
            self._costs = design_run_costs(self.config)
        costs = self._costs
        done = sum(costs[:self.done])
        return self.elapsed / done * sum(costs[self.done:]) if done > 0 else None

    def verdict(self, margin: float = 0.0, half_width: float | None = None):
        """The paired verdict of the finished repetitions against TS(Update) (None: the design is TS(Update), or
        repetition 0 has not finished)."""
        from bots_engine.export.verdict import paired_verdict
        from bots_engine.methods import get_method

        results = [r for r in [self.result, *self.rep_results] if r is not None]
        k = min(len(results), len(self.reference_returns))
        if k == 0:
            return None
        return paired_verdict(get_method(self.config.optimiser.method).label,
                              [float(r.metrics["study_average_return"]) for r in results[:k]],
                              get_method(REFERENCE).label, self.reference_returns[:k], margin, half_width)

    def partial_result(self):
        """The finished result of repetition 0, or its rounds so far as a StudyResult without recommendation."""
        if self.result is not None:
            return self.result
        if not self.rounds:
            raise RuntimeError("no round has run yet")
        return finish_study(self.config, 0, list(self.rounds), None, float("nan"), time.perf_counter() - self.seconds)

    def results(self) -> list:
        """StudyResult of every repetition run so far (repetition 0 possibly partial)."""
        if not self.rounds:
            return []
        return [self.partial_result(), *self.rep_results]

    def label(self) -> str:
        k, n = self.rounds_done, self.num_rounds
        rounds = f"{k} of {n} rounds finished (rounds 0-{n - 1}, round 0 the MRT)"
        if self.status == "running":
            if self.queued_at is not None:
                return f"waiting for a worker ({n} rounds to run)"
            if k < n:
                return f"running round {k}: {rounds}"
            return f"running: repetition {len(self.rep_results) + 2} of {self.reps}" if self.reps > 1 else \
                "running: scoring the recommendation"
        if self.status == "stopped":
            if k < n:
                return f"stopped after round {k - 1} ({rounds})" if k else "stopped before round 0 finished"
            return (f"stopped after repetition {len(self.rep_results) + 1} of {self.reps} "
                    "(all rounds of the first repetition finished)")
        if self.status == "failed":
            return f"failed in round {k}: {self.message}" if k < n else f"failed: {self.message}"
        return f"finished: rounds 0-{n - 1}" + (f", {self.reps} repetitions" if self.reps > 1 else "")

    def on_server_finish(self) -> None:
        if self.result is not None:
            record_pace(self.config, self.result.wall_seconds)

@dataclass
class CeilingJob(Job):
    """The class ceiling of one or more configs (Design & simulate, Compare): the search's steps as progress, Stop
    between steps; each finished ceiling is stored in the cache, so a stopped job keeps what it finished."""

    published = ("results",)

    kind: str = "ceiling"
    configs: list = field(default_factory=list)  # StudyConfig
    cache_dir: str = ""  # the server's cache folder (a worker process may have started with another environment)
    results: list = field(default_factory=list)  # ClassCeiling.to_dict() of each finished config, in order

    def __post_init__(self) -> None:
        from bots_engine.study.class_ceiling import ceiling_steps

        super().__post_init__()
        self.total = ceiling_steps() * max(1, len(self.configs))

    def work(self) -> None:
        from bots_engine.simulation.cache import cached_class_ceiling
        from bots_engine.study.class_ceiling import ceiling_steps

        per, n = ceiling_steps(), len(self.configs)
        for k, cfg in enumerate(self.configs):
            self.checkpoint()
            which = f"ceiling {k + 1} of {n}: " if n > 1 else ""

            def step(done: int, total: int, k=k, which=which) -> None:
                self.done = k * per + done
                self.detail = f"{which}search step {done} of {total} on simulated participants"
                self.checkpoint()

            self.detail = f"{which}starting the search"
            self.results.append(cached_class_ceiling(cfg, cache_dir=self.cache_dir or None, on_step=step).to_dict())
            self.done = (k + 1) * per


@dataclass
class CompareJob(Job):
    """Designs × methods, each a set of repetitions read from the result cache or computed (then stored there)."""

    published = ("results", "warnings")

    kind: str = "compare"
    combos: list = field(default_factory=list)  # dicts: source, method, config, reps
    cache_dir: str = ""
    results: list = field(default_factory=list)  # (combo, StudySummary, cached) in the order of ``combos``
    warnings: list = field(default_factory=list)  # cache entries that were refused (and recomputed), in words

    def __post_init__(self) -> None:
        super().__post_init__()
        self.total = sum(c["reps"] for c in self.combos) or 1

    def work(self) -> None:
        for k, combo in enumerate(self.combos):
            self.checkpoint()
            cfg, reps = combo["config"], combo["reps"]
            label = f"{k + 1} of {len(self.combos)}: {combo['source']} with {combo['method']}"
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", CacheEntryWarning)
                cached = load_cached_summary(cfg, reps, self.cache_dir)
            self.warnings.extend(f"{label}: {w.message} - recomputed" for w in caught
                                 if issubclass(w.category, CacheEntryWarning))
            if cached is None:
                self.detail = f"{label}, repetition 1 of {reps}"

                def progress(res, label=label, reps=reps) -> None:
                    self.done += 1
                    self.detail = f"{label}, repetition {min(res.repetition + 2, reps)} of {reps}"
                    self.checkpoint()

                summary = cached_summary(cfg, reps, self.cache_dir, workers=1, on_done=progress)
            else:
                summary = cached
                self.done += reps
            self.results.append((combo, summary, cached is not None))

    def on_server_finish(self) -> None:
        for combo, summary, cached in self.results:
            if not cached:
                record_pace(combo["config"], summary.seconds_per_study)


@dataclass
class ToyJob(Job):
    """The toy-MDP demonstration, with progress after every BOTS episode."""

    published = ("result", "seconds")

    kind: str = "toy"
    number: int = 1
    settings: ToyDemoSettings | None = None
    result: object | None = None
    seconds: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        self.total = self.settings.repetitions * self.settings.episodes

    def work(self) -> None:
        t0 = time.perf_counter()

        def progress(rep: int, episode: int) -> None:
            self.done = rep * self.settings.episodes + episode + 1
            self.detail = f"repetition {rep + 1} of {self.settings.repetitions}, episode {episode + 1}"
            self.checkpoint(frequent=True)

        self.result = toy_mdp_demo(self.number, self.settings, workers=1, on_progress=progress)
        self.seconds = time.perf_counter() - t0


@dataclass
class SweepJob(Job):
    """A scenario sweep run on a Dask cluster from the Scenarios page; its results land in ``folder``."""

    remote = False  # it only hands tasks to the cluster and records them: a server thread
    transient = ("client",)  # not kept when the finished job goes to disk

    kind: str = "sweep"
    sweep: object | None = None  # bots_engine.sweeps.spec.Sweep
    folder: str = ""
    client: object | None = None  # the process's Dask client
    where: str = ""
    skipped: int = 0
    dashboard: str | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        self.total = len({t.key for t in self.sweep.tasks}) or 1

    def work(self) -> None:
        from bots_engine.sweeps.runner import run_sweep

        def started(p) -> None:
            self.skipped, self.dashboard = p.skipped, p.dashboard
            self.done = p.skipped
            self.detail = f"{p.skipped} already done; running {p.total} on {self.where}"

        def progress(p) -> None:
            self.done = p.skipped + p.done
            self.detail = f"{p.done} of {p.total} run on {self.where}" + (f", {p.failed} failed" if p.failed else "")

        run_sweep(self.sweep, self.folder, client=self.client, on_start=started, on_progress=progress,
                  stop=lambda: self.stop_requested)
        self.done = self.total


@dataclass
class MrtSizeJob(Job):
    """How big must the MRT be (Design page): per candidate size, MRTs simulated in the design's world, each fitted
    and analysed by WCLS (:func:`bots_engine.calibration.mrt_size.size_curve`); with ``returns`` > 0 also the
    study's return per size (that many simulated studies each)."""

    published = ("result",)

    kind: str = "mrt-size"
    config: StudyConfig | None = None
    sizes: tuple = (10, 20, 40, 80)
    reps: int = 10
    returns: int = 0
    seed: int = 0
    result: dict | None = None

    def work(self) -> None:
        from bots_engine.calibration.mrt_size import size_curve

        config = self.config or StudyConfig()
        self.total = 1000
        share = 1000 if not self.returns else 600

        def progress(f: float) -> None:
            self.done = int(share * f)
            self.detail = f"simulating and fitting MRTs of {', '.join(map(str, self.sizes))} participants"
            self.checkpoint()

        out = size_curve(config, list(self.sizes), reps=self.reps, seed=self.seed, on_progress=progress)
        returns: list[dict] = []
        if self.returns:
            self.detail = f"simulating the study with an MRT of each size, {self.returns} times"
            self.checkpoint()

            def finished(record: dict) -> None:
                returns.append(record)
                self.done = share + int((1000 - share) * len(returns) / len(self.sizes))
                self.checkpoint()

            returns_by_mrt_size(config, list(self.sizes), self.returns, workers=1, on_size=finished)
        self.result = {k: v for k, v in out.items() if k != "sizes"} | {
            "sizes": [r.to_dict() for r in out["sizes"]], "returns": returns, "reps": self.reps}
        self.done = self.total


@dataclass
class CalibrateJob(Job):
    """A fit of the JITAI dynamics to an uploaded decision log or a study's recorded rounds (Calibrate page).

    ``data`` holds the uploaded CSV's bytes (or ``db`` a study file of the server's studies folder);
    the result is plain data the page draws and offers for download: ``fit.json``'s document, the
    parameter table, the checks, ``fitted.toml``, the draws and ``report.html``.
    """

    published = ("result",)

    kind: str = "calibrate"
    data: bytes = b""
    file_name: str = "log.csv"
    db: str = ""
    config: StudyConfig | None = None
    fixed: dict = field(default_factory=dict)
    draws: int = 20
    seed: int = 0
    result: dict | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        self.total = 3

    def work(self) -> None:
        import tomli_w

        from bots_engine.calibration.checks import posterior_predictive, verdict
        from bots_engine.calibration.data import panel_from_store, read_log
        from bots_engine.calibration.fit import fit_log
        from bots_engine.calibration.results import describe, fit_document, scenario_name, scenario_table
        from bots_engine.export.calibration import parameter_table, report_html

        self.detail = "reading the log"
        config = self.config or StudyConfig()
        warnings: list[str] = []
        if self.db:
            panel, config = panel_from_store(self.db)
        else:
            panel, warnings = read_log(self.data, config, self.file_name)
        self.data = b""  # not kept in the job once read
        self.done, self.detail = 1, f"fitting {panel.n} participants, {panel.num_rows} logged days"
        self.checkpoint()
        fit = fit_log(panel, config.dynamics, self.fixed, seed=self.seed)
        self.done, self.detail = 2, "checking the fit against replays of the logged design"
        self.checkpoint()
        checks = posterior_predictive(fit)
        name = scenario_name(panel.source)
        description = describe(fit, checks)
        draws = [tomli_w.dumps(scenario_table(w, f"{name}-draw-{i:02d}", f"Draw {i} of {self.draws} from the fit's "
                                              "uncertainty. " + description))
                 for i, w in enumerate(fit.draws(self.draws), start=1)]
        self.result = {
            "name": name, "verdict": verdict(checks), "document": fit_document(fit, checks, config, self.draws),
            "table": parameter_table(fit).to_dict(orient="records"), "warnings": warnings, "notes": list(fit.notes),
            "checks": {k: c.to_dict() | {"name": k} for k, c in checks.items()},
            "fitted_toml": tomli_w.dumps(scenario_table(fit.dynamics, name, description)), "draws_toml": draws,
            "report_html": report_html(fit, checks, f"Fit of the JITAI dynamics: {name}"),
            "dynamics": fit.dynamics.model_dump(mode="json"), "config": config.to_dict(),
        }
        self.done = 3


@dataclass
class ReplanJob(Job):
    """Re-plan a real study between rounds (Run a study page): fit its recorded rounds, then simulate each candidate
    remaining schedule and method in the fitted world and its draws. Writes nothing to the study."""

    published = ("results", "left", "next_round")

    kind: str = "replan"
    db: str = ""
    schedules: tuple = ()
    methods: tuple = ()
    spaces: tuple = ()  # empty: the study's
    worlds: int = 10
    seed: int = 0
    results: list = field(default_factory=list)
    left: int = 0
    next_round: int = -1  # the round the candidates start at (adopting needs the study still there)

    def work(self) -> None:
        from bots_engine.calibration.data import panel_from_store
        from bots_engine.calibration.fit import fit_log
        from bots_engine.calibration.replan import candidate_config, parse_candidates, replan, study_point

        candidates = parse_candidates(list(self.schedules), list(self.methods), list(self.spaces))
        point = study_point(self.db)
        for c in candidates:
            candidate_config(point, c)
        self.left = point.participants_left
        self.next_round = point.next_round
        self.detail = "fitting the recorded rounds"
        panel, config = panel_from_store(self.db)
        fit = fit_log(panel, config.dynamics, seed=self.seed)
        worlds = [fit.dynamics] + fit.draws(self.worlds - 1, seed=self.seed + 1)
        self.total = 1000

        def progress(f: float) -> None:
            self.done = int(1000 * f)
            self.detail = f"simulating the candidates in {len(worlds)} worlds"
            self.checkpoint()

        self.results = [r.to_dict() for r in replan(point, candidates, worlds, on_progress=progress)]
        self.done = self.total
