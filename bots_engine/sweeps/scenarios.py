"""Dynamics scenarios: named overlays on a design's dynamics (and, where it matters, its episode length).

A trial designer does not know the true dynamics of their participants; a scenario is one
plausible "truth" to test a design against. It is a small TOML file::

    name = "fast-habituation"
    description = "Participants tire of messages three times faster ..."
    [dynamics]
    habituation_increment = 0.15
    [schedule]              # optional: only episode_length may change
    episode_length = 20

:func:`load_scenario` finds a scenario by name in ``presets/scenarios/`` (or ``$BOTS_PRESETS_DIR``)
or by file path; :meth:`Scenario.apply` overlays it on any design and returns a full, validated
study config. Anything else in the file - another section, a field the dynamics do not have, a
value out of range - is refused with a message naming it.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import cast

from ..common import PRESETS_ENV, presets_dir
from ..config import MAX_CONFIG_BYTES, ConfigError, DynamicsConfig, StudyConfig

ENV_VAR = PRESETS_ENV  # "BOTS_PRESETS_DIR": presets_dir() (bots_engine.common) honours it
ALLOWED_SCHEDULE = ("episode_length",)


@dataclass(frozen=True)
class Scenario:
    """A named overlay: ``dynamics`` fields and, optionally, ``schedule.episode_length``."""

    name: str
    description: str
    dynamics: dict = field(default_factory=dict)
    schedule: dict = field(default_factory=dict)
    source: str = ""  # the file it came from

    def apply(self, config: StudyConfig) -> StudyConfig:
        """``config`` with this scenario's dynamics (and episode length); ``ConfigError`` names the field."""
        try:
            return config.with_overrides(dynamics=self.dynamics, schedule=self.schedule)
        except ConfigError as exc:
            raise ConfigError([f"scenario {self.name!r}: {p}" for p in exc.problems]) from None

    def to_dict(self) -> dict:
        return {"name": self.name, "description": self.description, "dynamics": dict(self.dynamics),
                "schedule": dict(self.schedule)}


def scenario_from_dict(data: dict, source: str = "scenario") -> Scenario:
    """A :class:`Scenario` from a TOML table, every field checked against the config."""
    problems = []
    unknown = sorted(set(data) - {"name", "description", "dynamics", "schedule"})
    if unknown:
        problems.append(f"{source}: unknown key(s) {unknown}; a scenario has name, description, [dynamics] and "
                        "[schedule] (episode_length only)")
    name = data.get("name")
    if not isinstance(name, str) or not name.strip():
        problems.append(f"{source}: name: give the scenario a name")
    description = data.get("description", "")
    if not isinstance(description, str) or not description.strip():
        problems.append(f"{source}: description: say in one line what the scenario assumes and why it matters")
    dynamics = data.get("dynamics", {})
    schedule = data.get("schedule", {})
    if not isinstance(dynamics, dict) or not isinstance(schedule, dict):
        problems.append(f"{source}: [dynamics] and [schedule] must be tables")
        raise ConfigError(problems)
    bad_dyn = sorted(set(dynamics) - set(DynamicsConfig.model_fields))
    if bad_dyn:
        problems.append(f"{source}: dynamics: unknown field(s) {bad_dyn}")
    bad_sched = sorted(set(schedule) - set(ALLOWED_SCHEDULE))
    if bad_sched:
        problems.append(f"{source}: schedule: a scenario may set only {', '.join(ALLOWED_SCHEDULE)}, got {bad_sched}")
    if problems:
        raise ConfigError(problems)
    scenario = Scenario(cast(str, name).strip(), description.strip(), dict(dynamics), dict(schedule), source)
    scenario.apply(StudyConfig())  # every value within its allowed range
    return scenario


def load_scenario(name_or_path: str | Path) -> Scenario:
    """The scenario called ``name_or_path`` in the presets, or the one in that file."""
    text = str(name_or_path)
    path = Path(text)
    if not (text.endswith(".toml") or path.is_file()):
        path = presets_dir() / "scenarios" / f"{text}.toml"
        if not path.is_file():
            known = ", ".join(list_scenarios()) or "none found"
            raise ConfigError([f"scenario {text!r}: no such scenario (known: {known}); give a name from "
                               f"{presets_dir() / 'scenarios'} or a TOML file"])
    elif not path.is_file():
        raise ConfigError([f"scenario file {text!r} does not exist"])
    if path.stat().st_size > MAX_CONFIG_BYTES:
        raise ConfigError([f"{path}: too large to be a scenario"])
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, RecursionError) as exc:
        raise ConfigError([f"{path}: not a valid TOML scenario ({exc})"]) from None
    return scenario_from_dict(data, str(path))


def list_scenarios() -> list[str]:
    """Names of the scenarios shipped in ``presets/scenarios/``, the default first."""
    folder = presets_dir() / "scenarios"
    names = sorted(p.stem for p in folder.glob("*.toml")) if folder.is_dir() else []
    return sorted(names, key=lambda n: (n != "default", n))
