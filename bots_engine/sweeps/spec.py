"""A sweep file and its expansion into tasks: designs × scenarios × methods × spaces × repetitions.

A sweep file (TOML)::

    name = "robustness"
    description = "Which schedule holds up across the dynamics we cannot know?"
    seed = 0                      # every task of repetition r uses (seed, r): common random numbers
    repetitions = 10
    reference = "ts-update"       # paired gains are against this method (added to the methods if missing)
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
or an empty grid, is one message naming it (:class:`~bots_engine.config.ConfigError`).
"""

from __future__ import annotations

import hashlib
import json
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from ..config import MAX_CONFIG_BYTES, SPACES, ConfigError, StudyConfig, format_validation_error
from ..export.cache import simulation_settings
from ..methods import METHOD_NAMES, get_method
from ..provenance import engine_fingerprint
from .scenarios import Scenario, load_scenario, presets_dir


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


def read_sweep(path: str | Path) -> Sweep:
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
    return sweep_from_dict(data, path.parent.resolve(), str(path), text)


def sweep_from_dict(data: dict, base: Path, source: str = "sweep", text: str = "") -> Sweep:
    """Validate and expand a sweep given as a dict (presets are looked up next to ``base``, then in presets/)."""
    try:
        spec = SweepSpec.model_validate(data)
    except ValidationError as exc:
        raise ConfigError([f"{source}: {p}" for p in format_validation_error(exc)]) from None
    problems: list[str] = []
    scenarios = []
    for name in dict.fromkeys(spec.scenarios):
        try:
            scenarios.append(load_scenario(name if not (base / name).is_file() else base / name))
        except ConfigError as exc:
            problems += exc.problems
    points: list[DesignPoint] = []
    for entry in spec.designs:
        try:
            points += _design_points(entry, base)
        except ConfigError as exc:
            problems += [f"design {entry.name!r}: {p}" for p in exc.problems]
    labels = [p.label for p in points]
    if len(set(labels)) != len(labels):
        problems.append(f"designs: two design points share a name ({sorted({x for x in labels if labels.count(x) > 1})})")
    if problems:
        raise ConfigError([f"{source}: {p}" if not p.startswith(source) else p for p in problems])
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
                    for rep in range(spec.repetitions):
                        tasks.append(Task(task_key(base_cfg, rep), point.label, point.entry, point.axis_field,
                                          point.axis_value, scenario.name, method, space if searches else "-", rep,
                                          base_cfg))
    if problems:
        raise ConfigError([f"{source}: {p}" for p in problems[:20]])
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
    for value in entry.vary.values:
        override: dict = {section_path[-1]: value}
        for part in reversed(section_path[:-1]):
            override = {part: override}
        try:
            cfg = config.with_overrides(**override)
        except ConfigError as exc:
            raise ConfigError([f"vary {entry.vary.field} = {value!r}: {p}" for p in exc.problems]) from None
        label = f"{entry.name}: {section_path[-1]}={value}"
        points.append(DesignPoint(entry.name, label, entry.vary.field, value, cfg.with_overrides(name=label)))
    return points
