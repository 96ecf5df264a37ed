"""A sweep file and its expansion into tasks: designs × scenarios × methods × spaces × repetitions.

A sweep file (TOML)::

    name = "robustness"
    description = "Which schedule holds up across the dynamics we cannot know?"
    seed = 0                      # every task of repetition r uses (seed, r): common random numbers
    repetitions = 10
    reference = "ts-update"       # paired gains are against this method (added to the methods if missing)
    margin = 0.0                  # optional: the gain that matters, for P(gain > margin) (return units)
    half_width = 30.0             # optional: the interval half-width a decision needs (default 2% of the reference)
    methods = ["turbo-qei"]
    spaces = ["beta", "beta+sigma_a"]
    scenarios = ["default", "fast-habituation"]      # names in presets/scenarios/ or TOML files

    [[designs]]
    name = "R14B10"
    preset = "figure1-r14b10.toml"                   # next to the sweep file, or a name in presets/
    overrides = { optimiser = { mc_samples = 64 } }  # optional, merged into the preset
                                                     # (or: config = { ... }, a whole study config inline)

    [[designs]]
    name = "pilot size"
    preset = "default.toml"
    vary = { field = "schedule.mrt_size", values = [5, 10, 20, 40] }   # a curve of the outcome against it

A design with ``vary`` becomes one design point per value (its ``axis``), which the report draws as
a curve - the pilot-size, budget and number-of-rounds questions. Every task is one repetition of
one (design point, scenario, method, space); methods that search no space (standard TS, deep RL)
run once per design point and scenario, with the space shown as ``-``. Each task is keyed by a hash
of its resolved simulation settings, the repetition and the engine fingerprint
(:func:`task_key`), so a finished task is never run again and a grown sweep reuses what is there.

Everything is checked before any task runs: an unknown scenario, design, method, space or field,
or an empty grid, is one message naming it (:class:`~bots_engine.config.ConfigError`). So are:

* a sweep of more than ``max_tasks`` tasks (:data:`MAX_TASKS` by default; ``bots sweep --max-tasks N``):
  the count (:func:`count_tasks`) is the product of the grid's sizes, computed before anything is
  expanded, so a 1e10-task sweep is a message, not a hang;
* two different scenario files under one name (the name keys the results: their rows would be
  merged), including a file that takes a shipped scenario's name but differs from it;
* a ``vary`` or an ``overrides`` of a field the sweep itself sets in every task - ``seed``,
  ``repetitions``, ``optimiser.method``, ``policy.space``, ``name``, or a field one of its scenarios
  sets - since the sweep would silently override the value.

``vary`` values that are equal once validated (``[2, 2.0]``, or any two that give the same study
config) are **one** design point, labelled with the first of them.
"""

from __future__ import annotations

import hashlib
import json
import tomllib
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from ..config import MAX_CONFIG_BYTES, SPACES, ConfigError, StudyConfig, format_validation_error, simulation_settings
from ..methods import METHOD_NAMES, get_method
from ..provenance import engine_fingerprint
from .scenarios import Scenario, load_scenario, presets_dir

MAX_TASKS = 20_000  # the default bound on a sweep's tasks (bots sweep --max-tasks N to change it)
# fields every task of a sweep gets from the sweep itself (a vary or overrides of them would be silently overridden)
SWEEP_SET = {"seed": "the sweep's seed", "repetitions": "one repetition per task (the sweep's repetitions)",
             "optimiser.method": "the sweep's methods", "policy.space": "the sweep's spaces",
             "name": "the design point's label"}


class Vary(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    field: str = Field(..., description="a dotted config field, e.g. schedule.mrt_size")
    values: list[Any] = Field(..., min_length=1, max_length=100)


class DesignEntry(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field(..., min_length=1, max_length=100)
    preset: str | None = Field(None, description="a study TOML next to the sweep file, or a preset name")
    config: dict[str, Any] | None = Field(None, description="a whole study config inline (instead of a preset)")
    overrides: dict[str, Any] = Field(default_factory=dict)
    vary: Vary | None = None


class SweepSpec(BaseModel):
    """The validated content of a sweep file."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field("sweep", min_length=1, max_length=100)
    description: str = ""
    seed: int = Field(0, ge=0, le=2**63 - 1)
    repetitions: int = Field(..., ge=1, le=10_000)
    reference: str | None = Field("ts-update", description="the method paired gains are measured against")
    margin: float = Field(0.0, ge=0.0, le=1e9, description="the gain over the reference that matters, in return units "
                                                          "(the verdict's P(gain > margin); 0: any gain)")
    half_width: float | None = Field(None, gt=0.0, le=1e9,
                                     description="the 95% interval half-width a decision needs, in return units "
                                                 "(default: 2% of the reference's mean return)")
    methods: list[str] = Field(..., min_length=1)
    spaces: list[str] = Field(["beta"], min_length=1)
    scenarios: list[str] = Field(["default"], min_length=1)
    designs: list[DesignEntry] = Field(..., min_length=1)

    @field_validator("methods")
    @classmethod
    def _known_methods(cls, v: list[str]) -> list[str]:
        bad = [m for m in v if m not in METHOD_NAMES]
        if bad:
            raise ValueError(f"unknown method(s) {bad}; allowed: {', '.join(METHOD_NAMES)}")
        return list(dict.fromkeys(v))

    @field_validator("reference")
    @classmethod
    def _known_reference(cls, v: str | None) -> str | None:
        if v is not None and v not in METHOD_NAMES:
            raise ValueError(f"unknown method {v!r}; allowed: {', '.join(METHOD_NAMES)}")
        return v

    @field_validator("spaces")
    @classmethod
    def _known_spaces(cls, v: list[str]) -> list[str]:
        bad = [s for s in v if s not in SPACES]
        if bad:
            raise ValueError(f"unknown space(s) {bad}; allowed: {', '.join(SPACES)}")
        return list(dict.fromkeys(v))

    @property
    def all_methods(self) -> list[str]:
        """The methods to run: the listed ones and the reference."""
        return list(dict.fromkeys([*self.methods, *([self.reference] if self.reference else [])]))


@dataclass(frozen=True)
class DesignPoint:
    """One design of the grid: an entry, or one value of an entry's ``vary`` axis."""

    entry: str
    label: str
    axis_field: str | None
    axis_value: Any
    config: StudyConfig


@dataclass(frozen=True)
class Task:
    """One study repetition to run: where it sits in the grid, its resolved config and its key."""

    key: str
    design: str  # the design point's label
    entry: str
    axis_field: str | None
    axis_value: Any
    scenario: str
    method: str
    space: str  # "-" for methods that search no space
    repetition: int
    config: StudyConfig

    def row(self) -> dict:
        return {"key": self.key, "design": self.design, "entry": self.entry, "axis_field": self.axis_field,
                "axis_value": self.axis_value, "scenario": self.scenario, "method": self.method, "space": self.space,
                "rep": self.repetition}


def task_key(config: StudyConfig, repetition: int) -> str:
    """sha256 of what determines a task's result: its simulation settings, the repetition, the engine."""
    text = json.dumps({"settings": simulation_settings(config), "rep": int(repetition), "engine": engine_fingerprint()},
                      sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _task_keys(config: StudyConfig, repetitions: int) -> list[str]:
    """:func:`task_key` of repetitions 0..n-1 (the settings serialised once; the same keys)."""
    settings = json.dumps(simulation_settings(config), sort_keys=True, separators=(",", ":"))
    engine = json.dumps(engine_fingerprint())
    return [hashlib.sha256(f'{{"engine":{engine},"rep":{rep},"settings":{settings}}}'.encode("utf-8")).hexdigest()
            for rep in range(repetitions)]


@dataclass(frozen=True)
class Sweep:
    """A sweep ready to run: its spec, the scenarios and design points it names, and every task in order."""

    spec: SweepSpec
    source: str
    text: str
    base: Path
    scenarios: list[Scenario]
    points: list[DesignPoint]
    tasks: list[Task]


def _value_key(value: Any) -> Any:
    """A hashable key under which equal values (2 and 2.0, [1, 2] and [1.0, 2]) coincide."""
    if isinstance(value, bool):
        return ("bool", value)
    if isinstance(value, (int, float)):
        return ("number", value)
    if isinstance(value, (list, tuple)):
        return ("list", tuple(_value_key(v) for v in value))
    if isinstance(value, dict):
        return ("dict", tuple(sorted((str(k), _value_key(v)) for k, v in value.items())))
    return (type(value).__name__, repr(value))


def _spec_of(data: dict | SweepSpec, source: str = "sweep") -> SweepSpec:
    if isinstance(data, SweepSpec):
        return data
    if not isinstance(data, dict):
        raise ConfigError([f"{source}: a sweep is a table of settings, got {type(data).__name__}"])
    try:
        return SweepSpec.model_validate(data)
    except ValidationError as exc:
        raise ConfigError([f"{source}: {p}" for p in format_validation_error(exc)]) from None


def grid_sizes(data: dict | SweepSpec, source: str = "sweep") -> dict[str, int]:
    """The sizes whose product is the number of tasks: design points, scenarios, method/space runs, repetitions."""
    spec = _spec_of(data, source)
    points = sum(len({_value_key(v) for v in e.vary.values}) if e.vary else 1 for e in spec.designs)
    runs = sum(len(spec.spaces) if get_method(m).searches_space else 1 for m in spec.all_methods)
    return {"design points": points, "scenarios": len(dict.fromkeys(spec.scenarios)), "method/space runs": runs,
            "repetitions": spec.repetitions}


def count_tasks(data: dict | SweepSpec, source: str = "sweep") -> int:
    """The number of tasks of a sweep (a dict as in a sweep file, or a :class:`SweepSpec`), without expanding it.

    The product of the grid's sizes (:func:`grid_sizes`): microseconds for any sweep. It is an upper
    bound of ``len(sweep.tasks)`` - equal unless two ``vary`` values or two scenario entries turn out
    to be the same once validated. ``ConfigError`` when ``data`` is not a valid sweep.
    """
    n = 1
    for size in grid_sizes(data, source).values():
        n *= size
    return n


def check_task_count(data: dict | SweepSpec, max_tasks: int | None = MAX_TASKS, source: str = "sweep") -> int:
    """:func:`count_tasks`, or ``ConfigError`` giving the count, its factors and the limit when it is above ``max_tasks``."""
    sizes = grid_sizes(data, source)
    n = count_tasks(data, source)
    if max_tasks is not None and n > max_tasks:
        factors = " x ".join(f"{v:,} {k}" for k, v in sizes.items())
        raise ConfigError([f"{source}: {factors} = {n:,} tasks, more than the limit of {max_tasks:,} tasks; make the "
                           "grid smaller, or raise the limit (bots sweep/report --max-tasks N) if you mean it"])
    return n


def read_sweep(path: str | Path, max_tasks: int | None = MAX_TASKS) -> Sweep:
    """Read, validate and expand a sweep file; ``ConfigError`` names every problem before anything runs."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError([f"{path}: is a folder; give the sweep file (TOML)"])
    if not path.is_file():
        raise ConfigError([f"sweep file {str(path)!r} does not exist"])
    if path.stat().st_size > MAX_CONFIG_BYTES:
        raise ConfigError([f"{path}: too large to be a sweep file"])
    try:
        text = path.read_text(encoding="utf-8")
        data = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, RecursionError) as exc:
        raise ConfigError([f"{path}: not a valid TOML sweep file ({exc})"]) from None
    return sweep_from_dict(data, path.parent.resolve(), str(path), text, max_tasks=max_tasks)


def _first(problems: list[str], n: int = 20) -> list[str]:
    return problems if len(problems) <= n else [*problems[:n], f"... and {len(problems) - n:,} more"]


def _same_scenario(a: Scenario, b: Scenario) -> bool:
    return a.dynamics == b.dynamics and a.schedule == b.schedule


def _load_scenarios(spec: SweepSpec, base: Path) -> tuple[list[Scenario], list[str]]:
    """The sweep's scenarios, one per name; two different files under one name are a problem naming both."""
    problems: list[str] = []
    scenarios: dict[str, Scenario] = {}
    for name in dict.fromkeys(spec.scenarios):
        try:
            sc = load_scenario(name if not (base / name).is_file() else base / name)
        except ConfigError as exc:
            problems += exc.problems
            continue
        prior = scenarios.get(sc.name)
        if prior is not None:
            if not _same_scenario(prior, sc):
                problems.append(f"scenarios: two different files are both named {sc.name!r} ({prior.source} and "
                                f"{sc.source}); their results would be merged under one name - give each scenario a "
                                "name of its own")
            continue  # the same scenario twice (a name and its file): one
        shipped = presets_dir() / "scenarios" / f"{sc.name}.toml"
        if shipped.is_file() and Path(sc.source).resolve() != shipped.resolve():
            try:
                original = load_scenario(shipped)
            except ConfigError:
                original = None
            if original is not None and original.name == sc.name and not _same_scenario(original, sc):
                problems.append(f"scenario file {sc.source} is named {sc.name!r}, the name of the shipped scenario "
                                f"{shipped}, but its dynamics differ from it; give it a name of its own")
                continue
        scenarios[sc.name] = sc
    return list(scenarios.values()), problems


def _dotted(tree: dict, prefix: str = "") -> list[str]:
    out = []
    for key, value in tree.items():
        path = f"{prefix}{key}"
        out += _dotted(value, path + ".") if isinstance(value, dict) and value else [path]
    return out


def _overlaps(a: str, b: str) -> bool:
    return a == b or a.startswith(b + ".") or b.startswith(a + ".")


def _sweep_set_fields(scenarios: list[Scenario]) -> dict[str, str]:
    fields = dict(SWEEP_SET)
    for sc in scenarios:
        for section, values in (("dynamics", sc.dynamics), ("schedule", sc.schedule)):
            for key in values:
                fields.setdefault(f"{section}.{key}", f"scenario {sc.name!r}")
    return fields


def _overridden(spec: SweepSpec, scenarios: list[Scenario]) -> list[str]:
    """A ``vary`` or ``overrides`` of a field the sweep sets in every task: it would be silently overridden."""
    fields = _sweep_set_fields(scenarios)
    problems = []
    for entry in spec.designs:
        asked = [(f"overrides {f}", f) for f in _dotted(entry.overrides)]
        if entry.vary is not None:
            asked.append((f"vary {entry.vary.field}", entry.vary.field))
        for what, field in asked:
            hit = next((g for g in fields if _overlaps(field, g)), None)
            if hit is not None:
                problems.append(f"design {entry.name!r}: {what}: the sweep itself sets {hit} ({fields[hit]}), so "
                                "these values would be silently overridden; list them in the sweep's own setting "
                                "(seed, methods, spaces, scenarios) instead, or vary another field")
    return problems


def sweep_from_dict(data: dict, base: Path, source: str = "sweep", text: str = "",
                    max_tasks: int | None = MAX_TASKS) -> Sweep:
    """Validate and expand a sweep given as a dict (presets are looked up next to ``base``, then in presets/).

    The number of tasks is checked against ``max_tasks`` (``None``: no limit) before anything is
    expanded (:func:`check_task_count`).
    """
    spec = _spec_of(data, source)
    check_task_count(spec, max_tasks, source)
    scenarios, problems = _load_scenarios(spec, base)
    problems += _overridden(spec, scenarios)
    points: list[DesignPoint] = []
    for entry in spec.designs:
        try:
            points += _design_points(entry, base)
        except ConfigError as exc:
            problems += [f"design {entry.name!r}: {p}" for p in exc.problems]
    counts = Counter(p.label for p in points)
    shared = sorted(label for label, n in counts.items() if n > 1)
    if shared:
        problems.append(f"designs: two design points share a name ({shared[:10]})")
    if problems:
        raise ConfigError(_first([f"{source}: {p}" if not p.startswith(source) else p for p in problems]))
    tasks = []
    for point in points:
        for scenario in scenarios:
            for method in spec.all_methods:
                searches = get_method(method).searches_space
                for space in (spec.spaces if searches else spec.spaces[:1]):
                    try:
                        base_cfg = scenario.apply(point.config).with_overrides(
                            optimiser={"method": method}, policy={"space": space}, seed=spec.seed, repetitions=1)
                    except ConfigError as exc:
                        problems += [f"design {point.label!r} with {scenario.name}, {method}, {space}: {p}"
                                     for p in exc.problems]
                        continue
                    for rep, key in enumerate(_task_keys(base_cfg, spec.repetitions)):
                        tasks.append(Task(key, point.label, point.entry, point.axis_field,
                                          point.axis_value, scenario.name, method, space if searches else "-", rep,
                                          base_cfg))
    if problems:
        raise ConfigError(_first([f"{source}: {p}" for p in problems]))
    if not tasks:
        raise ConfigError([f"{source}: the grid is empty (no design, scenario or method)"])
    return Sweep(spec, source, text, base, scenarios, points, tasks)


def _design_points(entry: DesignEntry, base: Path) -> list[DesignPoint]:
    if entry.preset is not None and entry.config is not None:
        raise ConfigError(["give a preset or an inline config, not both"])
    if entry.config is not None:
        config = StudyConfig.from_dict(entry.config)
    elif entry.preset is None:
        config = StudyConfig()
    else:
        found = next((p for p in (base / entry.preset, presets_dir() / entry.preset) if p.is_file()), None)
        if found is None:
            raise ConfigError([f"preset {entry.preset!r}: not found next to the sweep file or in {presets_dir()}"])
        config = StudyConfig.from_toml(found)
    config = config.with_overrides(**entry.overrides) if entry.overrides else config
    config = config.with_overrides(name=entry.name)
    if entry.vary is None:
        return [DesignPoint(entry.name, entry.name, None, None, config)]
    section_path = entry.vary.field.split(".")
    points = []
    seen: set[str] = set()
    for value in entry.vary.values:
        override: dict = {section_path[-1]: value}
        for part in reversed(section_path[:-1]):
            override = {part: override}
        try:
            cfg = config.with_overrides(**override)
        except ConfigError as exc:
            raise ConfigError([f"vary {entry.vary.field} = {value!r}: {p}" for p in exc.problems]) from None
        settings = json.dumps(simulation_settings(cfg), sort_keys=True, default=str)
        if settings in seen:  # equal to an earlier value once validated (2 and 2.0): one design point
            continue
        seen.add(settings)
        label = f"{entry.name}: {section_path[-1]}={value}"
        points.append(DesignPoint(entry.name, label, entry.vary.field, value, cfg.with_overrides(name=label)))
    return points
