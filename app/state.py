"""Session-state helpers and cached engine calls shared by the pages.

Streamlit reruns the page script on every widget interaction and interrupts a running script
when the user clicks anything. Everything a page must not lose therefore lives in
``st.session_state`` as plain objects: the current design (:func:`design_config`), the running or
finished simulated study (:class:`DesignRun`, whose :class:`SteppedStudy` holds every finished
round), the comparison results and the open real-study store. Deterministic engine results
(presets, the optimal ceiling, TS baselines) are cached with ``st.cache_data``.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import streamlit as st

from bots_engine.config import ConfigError, StudyConfig
from bots_engine.simulation import SteppedStudy

ROOT = Path(__file__).resolve().parent.parent
PRESETS_DIR = ROOT / "presets"
DEFAULT_PRESET = "default.toml"
STUDIES_ENV = "BOTS_STUDIES_DIR"

DESIGN_KEY = "design_config"  # the last valid StudyConfig of the design form
DESIGN_ERRORS_KEY = "design_errors"
RUN_KEY = "design_run"
FORM_STORE = "_widget_values"
WIDGET_PREFIXES = ("cfg.", "cmp.", "toy.", "study.", "design.")  # value widgets only (not buttons, uploads, charts)


# ----------------------------------------------------------------------------- widget state
def keep_widget_state() -> None:
    """Keep the values of the value widgets (form inputs, selections) across page switches.

    Streamlit drops a widget's value when another page is shown. Every run first copies the current
    values into a plain dict (``FORM_STORE``), then puts back the ones Streamlit has dropped, before
    any widget is drawn. Buttons, uploads and charts are not kept (their keys use other prefixes).
    """
    store = st.session_state.setdefault(FORM_STORE, {})
    for key in list(st.session_state.keys()):
        if isinstance(key, str) and key.startswith(WIDGET_PREFIXES):
            store[key] = st.session_state[key]
    for key, value in store.items():
        if key not in st.session_state:
            st.session_state[key] = value


def remember_widget_state() -> None:
    """Copy the value widgets into ``FORM_STORE`` (at the end of a run)."""
    store = st.session_state.setdefault(FORM_STORE, {})
    for key in list(st.session_state.keys()):
        if isinstance(key, str) and key.startswith(WIDGET_PREFIXES):
            store[key] = st.session_state[key]


def init_defaults(defaults: dict) -> None:
    """Give widgets their first value (once per session; afterwards the user's value stays)."""
    for k, v in defaults.items():
        if k not in st.session_state:
            st.session_state[k] = v


def valid_choice(key: str, options: list, default=None) -> None:
    """Give a select widget ``default`` (else its first option) when it has no value or one that is no longer offered."""
    if st.session_state.get(key) not in options and options:
        st.session_state[key] = options[0] if default is None else default


# ----------------------------------------------------------------------------- presets
@st.cache_data(show_spinner=False, ttl=30)  # presets added on disk appear within half a minute
def preset_names() -> list[str]:
    """The ``*.toml`` files in ``presets/``, the default first."""
    names = sorted(p.name for p in PRESETS_DIR.glob("*.toml"))
    return sorted(names, key=lambda n: (n != DEFAULT_PRESET, n))


def preset_config_json(name: str) -> str:
    """The preset's validated config as JSON (``ConfigError`` for a broken preset file)."""
    path = (PRESETS_DIR / name).resolve()
    if path.parent != PRESETS_DIR.resolve():
        raise ConfigError([f"preset {name!r} is not a file in {PRESETS_DIR}"])
    if not path.is_file():
        raise ConfigError([f"preset {name!r} does not exist in {PRESETS_DIR}"])
    return _preset_json(str(path), path.stat().st_mtime_ns)


@st.cache_data(show_spinner=False, max_entries=64)
def _preset_json(path: str, mtime_ns: int) -> str:
    """Keyed on the file's modification time, so an edited preset is read again."""
    return StudyConfig.from_toml(path).to_json()


def preset_config(name: str) -> StudyConfig:
    return StudyConfig.from_json(preset_config_json(name))


# ----------------------------------------------------------------------------- the current design
def design_config() -> StudyConfig:
    """The design of page 1 (the last valid one), else the default preset."""
    cfg = st.session_state.get(DESIGN_KEY)
    if cfg is None:
        cfg = preset_config(DEFAULT_PRESET)
    return cfg


def design_errors() -> list[str]:
    return list(st.session_state.get(DESIGN_ERRORS_KEY, []))


def set_design(config: StudyConfig | None, errors: list[str]) -> None:
    if config is not None:
        st.session_state[DESIGN_KEY] = config
    st.session_state[DESIGN_ERRORS_KEY] = list(errors)


# ----------------------------------------------------------------------------- a simulated run
def one_line(exc: BaseException) -> str:
    """A readable one-line message for an exception (no traceback)."""
    from bots_engine.storage import StoreError

    if isinstance(exc, ConfigError):
        return "; ".join(exc.problems)
    text = " ".join(str(exc).split())
    if isinstance(exc, (StoreError, ValueError, RuntimeError, OSError)) and text:
        return text
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


@dataclass
class DesignRun:
    """A simulated study started from page 1: repetition 0 round by round, then the other repetitions.

    ``status``: ``running`` (also while interrupted by a rerun: the page continues it), ``stopped``
    (Stop clicked), ``failed`` (an exception; ``message`` says why) or ``finished``.
    """

    config: StudyConfig
    stepper: SteppedStudy
    reps: int
    started: float = field(default_factory=time.time)
    status: str = "running"
    message: str = ""
    rep_results: list = field(default_factory=list)  # StudyResult of repetitions 1..reps-1
    summary: dict | None = None
    references: dict = field(default_factory=dict)  # label -> study-average return of the TS baselines
    optimal: float | None = None
    final_gp: object | None = None
    finished_at: float | None = None
    downloads: dict = field(default_factory=dict)  # CSV bytes of the result tables, keyed by name and progress

    @property
    def rounds(self) -> list:
        return self.stepper.rounds

    @property
    def rounds_done(self) -> int:
        return len(self.stepper.rounds)

    @property
    def num_rounds(self) -> int:
        return self.stepper.num_rounds

    @property
    def elapsed(self) -> float:
        return (self.finished_at or time.time()) - self.started

    def results(self) -> list:
        """StudyResult of every repetition run so far (repetition 0 possibly partial)."""
        if not self.stepper.rounds:
            return []
        return [self.stepper.partial_result(), *self.rep_results]

    def label(self) -> str:
        k, n = self.rounds_done, self.num_rounds
        if self.status == "running":
            if k < n:
                return f"running: round {k + 1} of {n}"
            return f"running: repetition {len(self.rep_results) + 2} of {self.reps}"
        if self.status == "stopped":
            if k < n:
                return f"stopped after round {k}" if k else "stopped before the first round finished"
            return (f"stopped after repetition {len(self.rep_results) + 1} of {self.reps} "
                    "(all rounds of repetition 0 finished)")
        if self.status == "failed":
            return f"failed in round {k}: {self.message}" if k < n else f"failed: {self.message}"
        return f"finished: {n} rounds" + (f", {self.reps} repetitions" if self.reps > 1 else "")


def current_run() -> DesignRun | None:
    return st.session_state.get(RUN_KEY)


def start_run(config: StudyConfig) -> None:
    st.session_state[RUN_KEY] = DesignRun(config=config, stepper=SteppedStudy(config, 0), reps=config.repetitions)


def stop_run() -> None:
    run = current_run()
    if run is not None and run.status == "running":
        run.status = "stopped"
        run.finished_at = time.time()


def clear_run() -> None:
    st.session_state.pop(RUN_KEY, None)


# ----------------------------------------------------------------------------- cached engine calls
@st.cache_data(show_spinner=False)
def optimal_ceiling(dynamics_json: str, episode_length: int) -> float | None:
    """``oracle.optimal_return`` for the dynamics (None where the engine defines no optimum)."""
    from bots_engine.config import DynamicsConfig
    from bots_engine.environment.oracle import optimal_return

    return optimal_return(DynamicsConfig.model_validate_json(dynamics_json), episode_length)


def optimal_for(config: StudyConfig) -> float | None:
    return optimal_ceiling(config.dynamics.model_dump_json(), config.schedule.episode_length)


@st.cache_data(show_spinner=False, max_entries=64)
def baseline_average(config_json: str, method: str) -> float:
    """Study-average return of repetition 0 of the same study run with a TS baseline method."""
    from bots_engine.simulation import run_study

    cfg = StudyConfig.from_json(config_json).with_overrides(optimiser={"method": method})
    return float(run_study(cfg, 0).metrics["study_average_return"])


def baseline_levels(config: StudyConfig) -> dict[str, float]:
    """``{"TS(Fixed) ...": level, "TS(Update) ...": level}`` for the design's schedule and dynamics."""
    payload = config.to_json()
    return {"TS(Fixed) study average": baseline_average(payload, "ts-fixed"),
            "TS(Update) study average": baseline_average(payload, "ts-update")}


def studies_folder_default() -> str:
    return os.environ.get(STUDIES_ENV) or "studies"
