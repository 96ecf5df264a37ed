"""The design form: one widget for every field of a ``StudyConfig``, read back into a config dict.

Widget keys are ``cfg.<section>.<field>`` (``cfg.schedule.mrt_size``,
``cfg.optimiser.trust_region.length_init``, ...); a pair ``(lo, hi)`` uses ``.0`` / ``.1``. The
form never checks values itself: :func:`form_dict` hands everything to
``StudyConfig.from_dict``, whose ``ConfigError.problems`` the page shows next to the form, so
what the dashboard accepts is exactly what ``bots run`` accepts.
"""

from __future__ import annotations

import datetime as dt
import types
import typing
from typing import Any, Literal, get_args, get_origin

import pandas as pd
import streamlit as st
from pydantic import BaseModel

from bots_engine.config import (
    FEATURE_NAMES,
    SPACES,
    BaselinesConfig,
    ConfigError,
    DynamicsConfig,
    GPConfig,
    OptimiserConfig,
    PolicyConfig,
    ScheduleConfig,
    StudyConfig,
    TrustRegionConfig,
)
from bots_engine.features import get_feature
from bots_engine.methods import METHOD_NAMES, METHODS, SETTINGS_SECTIONS, get_method, methods_help

DESIGN_PARAM = "design"  # the URL query parameter that holds the current design
SCHED_BASE = "sched_base"  # DataFrame of BO rounds the table editor starts from
SCHED_VERSION = "sched_version"  # bumped whenever the base changes, so the editor starts afresh
SCHED_ROWS = "sched_rows"  # the batch sizes as last edited (kept across page switches)
SCHED_DRAWN = "sched_drawn"  # the table editor was drawn in the last run of the Schedule tab
MODE_SHORTHAND, MODE_TABLE = "Shorthand (e.g. R14B10)", "Round by round (table)"

SPACE_HELP = {"beta": "β₁..β₃ (3 parameters)", "beta+sigma": "β₁..β₃, shared σ_Y (4)",
              "beta+sigma_a": "β₁..β₃, σ_Y0..σ_Y3 (7)"}

LABELS = {
    "name": "Study name", "seed": "Seed", "repetitions": "Repetitions",
    "habituation_decay": "Habituation decay δh", "habituation_increment": "Habituation increment εh",
    "disengagement_decay": "Disengagement decay δd", "disengagement_increment": "Disengagement increment εd",
    "baseline_steps": "Baseline steps μs (context 0, 1)", "generic_reward": "Generic-message gain ρ1",
    "tailored_reward": "Tailored-message gain ρ2", "wrong_tailored_reward": "Wrongly tailored gain ρ3",
    "disengagement_threshold": "Disengagement threshold", "context_noise": "Context noise σ",
    "day_one_hot": "Append a one-hot day-of-study vector", "variant": "Dynamics variant",
    "stochastic_kind": "Noise on h' and d'", "stochastic_width": "Uniform relative half-width a",
    "stochastic_concentration": "Beta concentration κ", "step_noise_sd": "Step-count noise sd σs",
    "mrt_size": "MRT participants (round 0)", "sobol_size": "Sobol participants (round 1)",
    "episode_length": "Episode length L (days)", "days_between_rounds": "Days between rounds",
    "start_date": "Start date of round 0", "space": "Parameter space", "beta_bounds": "Bounds of each β",
    "sigma_bounds": "Bounds of each σ_Y", "prior_mean": "Broad prior mean", "prior_variance": "Broad prior variance",
    "reward_noise_sd": "Reward-noise sd σ_Y", "prior_mode": "Prior mode", "probability_nodes": "Gauss-Hermite nodes",
    "mc_samples": "Quasi-MC samples", "num_restarts": "Acquisition restarts", "raw_samples": "Raw samples",
    "max_iterations": "L-BFGS iterations", "best_f": "qEI incumbent", "ts_candidates": "TuRBO(TS) candidates",
    "first_bo_round_global": "First BO round global", "recommendation_participants": "Participants to score the recommendation",
}
PRIOR_MODE_HELP = "fixed = TS(Fixed): the MRT prior for every later round; update = TS(Update): refit before each round"


def _label(name: str) -> str:
    return LABELS.get(name, name.replace("_", " ").capitalize())


def _is_model(tp: Any) -> bool:
    return isinstance(tp, type) and issubclass(tp, BaseModel)


def _unwrap_optional(tp: Any) -> tuple[Any, bool]:
    if get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return tp, False


# ----------------------------------------------------------------------------- config <-> widget state
class FieldEncoder:
    """How one config field lives in the form's widgets (``key`` is the field's ``cfg.<path>``).

    ``to_widgets`` puts the widget values for ``value`` into ``out``; ``from_widgets`` reads them
    back from ``state`` (the session state) as the value for ``StudyConfig.from_dict`` - unchecked:
    what the engine refuses, it names. The base class is a plain widget holding the value itself.
    """

    def to_widgets(self, key: str, value: Any, out: dict[str, Any]) -> None:
        out[key] = value

    def from_widgets(self, key: str, state: Any) -> Any:
        return state.get(key)


class _DateField(FieldEncoder):
    """A date input; the config reads ISO text."""

    def from_widgets(self, key: str, state: Any) -> Any:
        v = state.get(key)
        return v.isoformat() if isinstance(v, dt.date) else v


class _PairField(FieldEncoder):
    """A fixed-length tuple: one number input per item, ``<key>.0``, ``<key>.1``, ..."""

    def __init__(self, size: int):
        self.size = size

    def to_widgets(self, key: str, value: Any, out: dict[str, Any]) -> None:
        for k, v in enumerate(value):
            out[f"{key}.{k}"] = v

    def from_widgets(self, key: str, state: Any) -> Any:
        return [state.get(f"{key}.{k}") for k in range(self.size)]


class _IntListField(FieldEncoder):
    """A tuple of any length of integers (hidden layer sizes): one text input, comma-separated."""

    def to_widgets(self, key: str, value: Any, out: dict[str, Any]) -> None:
        out[key] = ", ".join(str(v) for v in value)

    def from_widgets(self, key: str, state: Any) -> Any:
        text = str(state.get(key, ""))
        parts = [p.strip() for p in text.replace(";", ",").split(",") if p.strip()]
        try:
            return [int(p) for p in parts]
        except ValueError:
            return text  # the engine names the field and shows what was given


class _FeaturesField(FieldEncoder):
    """``dynamics.observed_features``: a multiselect holding the list of letters."""

    def to_widgets(self, key: str, value: Any, out: dict[str, Any]) -> None:
        out[key] = list(value)

    def from_widgets(self, key: str, state: Any) -> Any:
        return list(state.get(key, []))


class _BudgetField(FieldEncoder):
    """``schedule.budget``: a checkbox ``<key>.on`` and a number input (140 while off)."""

    def to_widgets(self, key: str, value: Any, out: dict[str, Any]) -> None:
        out[key + ".on"] = value is not None
        out[key] = int(value) if value is not None else 140

    def from_widgets(self, key: str, state: Any) -> Any:
        return state.get(key) if state.get(key + ".on") else None


class _MrtProbabilitiesField(FieldEncoder):
    """``policy.mrt_action_probabilities``: a checkbox ``<key>.on`` and one input per action (0.25 each while off)."""

    def to_widgets(self, key: str, value: Any, out: dict[str, Any]) -> None:
        out[key + ".on"] = value is not None
        for a, p in enumerate(value or (0.25,) * 4):
            out[f"{key}.{a}"] = float(p)

    def from_widgets(self, key: str, state: Any) -> Any:
        return [state.get(f"{key}.{a}") for a in range(4)] if state.get(key + ".on") else None


class _BatchSizesField(FieldEncoder):
    """``schedule.batch_sizes``: the shorthand text or the round-by-round table, as the mode radio says.

    The table editor's rows are set by :func:`set_schedule_table` (its state is more than a value).
    """

    def to_widgets(self, key: str, value: Any, out: dict[str, Any]) -> None:
        sizes = list(value)
        out["cfg.schedule.mode"] = MODE_SHORTHAND if len(set(sizes)) == 1 else MODE_TABLE
        out["cfg.schedule.shorthand"] = f"R{2 + len(sizes)}B{sizes[0]}"  # the schedule's label when uniform

    def from_widgets(self, key: str, state: Any) -> Any:
        if state.get("cfg.schedule.mode", MODE_SHORTHAND) == MODE_SHORTHAND:
            return str(state.get("cfg.schedule.shorthand", ""))
        return list(state.get(SCHED_ROWS, []))


SPECIAL_FIELDS: dict[str, FieldEncoder] = {
    "cfg.schedule.batch_sizes": _BatchSizesField(),
    "cfg.schedule.budget": _BudgetField(),
    "cfg.dynamics.observed_features": _FeaturesField(),
    "cfg.policy.mrt_action_probabilities": _MrtProbabilitiesField(),
}
"""The fields whose widgets are not one widget of the field's type, by widget key."""


def _encoder(key: str, tp: Any) -> FieldEncoder:
    """The encoder of the field at ``key`` of (unwrapped) type ``tp``: its special one, else by type."""
    if key in SPECIAL_FIELDS:
        return SPECIAL_FIELDS[key]
    if get_origin(tp) is tuple:
        return _IntListField() if get_args(tp)[-1] is Ellipsis else _PairField(len(get_args(tp)))
    return _DateField() if tp is dt.date else FieldEncoder()


def _flatten(model: BaseModel, path: str, out: dict[str, Any]) -> None:
    """Every widget value of ``model`` (a section, recursively) into ``out``."""
    for name, info in type(model).model_fields.items():
        key, (tp, _) = f"{path}.{name}", _unwrap_optional(info.annotation)
        if _is_model(tp):
            _flatten(getattr(model, name), key, out)
        else:
            _encoder(key, tp).to_widgets(key, getattr(model, name), out)


def load_config_into_form(config: StudyConfig) -> None:
    """Fill every widget of the form from ``config`` (call from a callback or before the form is drawn)."""
    values: dict[str, Any] = {}
    _flatten(config, "cfg", values)
    for k, v in values.items():
        st.session_state[k] = v
    set_schedule_table(list(config.schedule.batch_sizes))


def set_schedule_table(sizes: list) -> None:
    # a row just added in the editor is still empty (None): keep it empty; the config check reports it
    column = pd.array([None if s is None or pd.isna(s) else int(s) for s in sizes], dtype="Int64")
    st.session_state[SCHED_BASE] = pd.DataFrame({"participants": column},
                                                index=pd.RangeIndex(2, 2 + len(sizes), name="round"))
    st.session_state[SCHED_ROWS] = list(sizes)
    st.session_state[SCHED_VERSION] = st.session_state.get(SCHED_VERSION, 0) + 1


def ensure_form_state(default: StudyConfig) -> str | None:
    """Fill a new session's form: from the design in the URL (a reload, a shared link), else ``default``.

    Returns a message when the URL's design could not be read (the form then holds ``default``).
    """
    if "cfg.name" in st.session_state:
        return None
    token = st.query_params.get(DESIGN_PARAM)
    if token:
        try:
            load_config_into_form(StudyConfig.from_url_token(token))
            return None
        except ConfigError as exc:
            load_config_into_form(default)
            return "; ".join(exc.problems) + " - the form shows the default design instead."
    load_config_into_form(default)
    return None


def keep_design_in_url(config: StudyConfig | None) -> None:
    """Put the current (valid) design in the URL, so that a reload or a copied link reopens it."""
    if config is None:
        return
    token = config.to_url_token()
    if token == StudyConfig().to_url_token():
        if DESIGN_PARAM in st.query_params:
            del st.query_params[DESIGN_PARAM]
    elif st.query_params.get(DESIGN_PARAM) != token:
        st.query_params[DESIGN_PARAM] = token


# ----------------------------------------------------------------------------- where a problem is in the form
TABS = {"dynamics": "Dynamics", "schedule": "Schedule", "baselines": "Deep-RL baselines", "optimiser": "Optimiser"}
METHOD_TAB_FIELDS = {"name", "seed", "repetitions", "policy.space", "policy.prior_mode", "policy.beta_bounds",
                     "policy.sigma_bounds", "optimiser.method"}
SECTION_LABELS = {"trust_region": "TuRBO trust region", "gp": "GP hyper-priors",
                  "reinforce": "REINFORCE", "dqn": "DQN", "ppo": "PPO"} | {
                      key: settings.title or key for key, settings in SETTINGS_SECTIONS.items()}
SPECIAL_LABELS = {"schedule.batch_sizes": "BO rounds", "schedule.budget": "Participant budget",
                  "optimiser.method": "Method", "policy.space": "Parameter space", "repetitions": "Repetitions",
                  "dynamics.observed_features": "Observed features",
                  "policy.mrt_action_probabilities": "Custom MRT randomisation"}


def where(path: str) -> str:
    """The form's place of a config field: ``schedule.mrt_size`` -> ``Schedule › MRT participants (round 0)``."""
    parts = [p for p in path.split(".") if not p.isdigit()]
    field = ".".join(parts)
    if not parts or field == "config":
        return "The design"
    if len(parts) == 1 and parts[0] in (*TABS, "policy"):
        return TABS.get(parts[0], "Prior & sampler")  # a check across the section's fields
    if field in METHOD_TAB_FIELDS or len(parts) == 1:
        tab = "Method & parameters"
    elif parts[0] == "policy":
        tab = "Prior & sampler"
    else:
        tab = TABS.get(parts[0], parts[0].capitalize())
    steps = [tab] + [SECTION_LABELS[p] for p in parts[1:-1] if p in SECTION_LABELS]
    steps.append(SPECIAL_LABELS.get(field, _label(parts[-1])))
    return " › ".join(steps)


def readable(problem: str) -> str:
    """An engine problem (``field.path: message``) with the field named as the form names it."""
    path, sep, message = problem.partition(": ")
    if not sep or " " in path:
        return problem
    return f"{where(path)}: {message}"


def refresh_schedule_table() -> None:
    """Restart the table editor from the last edited rows (after the design page was left)."""
    if SCHED_ROWS in st.session_state:
        set_schedule_table(st.session_state[SCHED_ROWS])


# ----------------------------------------------------------------------------- widgets
def _widget(key: str, name: str, info, disabled: bool = False) -> None:
    tp, optional = _unwrap_optional(info.annotation)
    help_text = info.description
    label = _label(name)
    if tp is bool:
        st.checkbox(label, key=key, help=help_text, disabled=disabled)
    elif tp is int:
        st.number_input(label, key=key, step=1, help=help_text, disabled=disabled)
    elif tp is float:
        st.number_input(label, key=key, format="%g", help=help_text, disabled=disabled)
    elif tp is str:
        st.text_input(label, key=key, help=help_text, disabled=disabled)
    elif tp is dt.date:
        st.date_input(label, key=key, help=help_text, disabled=disabled, min_value=dt.date(2000, 1, 1),
                      max_value=dt.date(2100, 12, 31))
    elif get_origin(tp) is Literal:
        st.selectbox(label, list(get_args(tp)), key=key, help=help_text, disabled=disabled)
    elif get_origin(tp) is tuple and get_args(tp)[-1] is Ellipsis:
        st.text_input(label, key=key, help=(help_text or "") + " (comma-separated integers)", disabled=disabled)
    elif get_origin(tp) is tuple:
        st.markdown(f"**{label}**", help=help_text)
        cols = st.columns(len(get_args(tp)))
        for k, col in enumerate(cols):
            with col:
                st.number_input(f"{label} [{k}]", key=f"{key}.{k}", format="%g", label_visibility="collapsed",
                                disabled=disabled)
    else:  # pragma: no cover - every StudyConfig field type is handled above
        raise TypeError(f"no widget for field {key} of type {tp}")


def _fields(model_cls: type[BaseModel], path: str, skip: tuple[str, ...] = (), columns: int = 3,
            disabled: dict[str, bool] | None = None) -> None:
    """Widgets for the plain fields of a section, laid out in ``columns`` columns."""
    items = [(n, i) for n, i in model_cls.model_fields.items()
             if n not in skip and not _is_model(_unwrap_optional(i.annotation)[0])]
    cols = st.columns(columns)
    for k, (name, info) in enumerate(items):
        with cols[k % columns]:
            _widget(f"{path}.{name}", name, info, disabled=(disabled or {}).get(name, False))


def _value(path: str, model_cls: type[BaseModel]) -> dict[str, Any]:
    """Read the widgets of a section (recursively) back into a dict for ``StudyConfig.from_dict``."""
    out: dict[str, Any] = {}
    for name, info in model_cls.model_fields.items():
        key, (tp, _) = f"{path}.{name}", _unwrap_optional(info.annotation)
        out[name] = _value(key, tp) if _is_model(tp) else _encoder(key, tp).from_widgets(key, st.session_state)
    return out


def form_dict() -> dict[str, Any]:
    """The whole form as a config dict (unvalidated)."""
    return _value("cfg", StudyConfig)


def build_config() -> tuple[StudyConfig | None, list[str]]:
    """``StudyConfig.from_dict(form_dict())`` and its problems (empty when valid)."""
    try:
        return StudyConfig.from_dict(form_dict()), []
    except ConfigError as exc:
        return None, exc.problems


# ----------------------------------------------------------------------------- the tabs
def _apply_shorthand() -> None:
    from bots_engine.config import parse_schedule

    try:
        set_schedule_table(list(parse_schedule(str(st.session_state.get("cfg.schedule.shorthand", "")))))
    except ValueError as exc:
        st.session_state["sched_shorthand_problem"] = str(exc)
    else:
        st.session_state.pop("sched_shorthand_problem", None)


def _schedule_tab() -> None:
    S = ScheduleConfig.model_fields
    c1, c2, c3 = st.columns(3)
    with c1:
        _widget("cfg.schedule.mrt_size", "mrt_size", S["mrt_size"])
        _widget("cfg.schedule.episode_length", "episode_length", S["episode_length"])
    with c2:
        _widget("cfg.schedule.sobol_size", "sobol_size", S["sobol_size"])
        _widget("cfg.schedule.days_between_rounds", "days_between_rounds", S["days_between_rounds"])
    with c3:
        _widget("cfg.schedule.start_date", "start_date", S["start_date"])
        st.checkbox("Check a participant budget", key="cfg.schedule.budget.on",
                    help="if on, the schedule must use exactly this many participants in all")
        st.number_input("Participant budget", key="cfg.schedule.budget", step=1,
                        disabled=not st.session_state.get("cfg.schedule.budget.on"), help=S["budget"].description)
    st.markdown("**BO rounds** (round 2 onwards)")
    st.radio("How to enter the BO rounds", [MODE_SHORTHAND, MODE_TABLE], key="cfg.schedule.mode", horizontal=True,
             help="RxBy = x rounds in all (MRT and Sobol included), the BO rounds of y participants each; "
                  "the table lets every round have its own size")
    if st.session_state.get("cfg.schedule.mode") == MODE_SHORTHAND:
        a, b = st.columns([2, 1])
        with a:
            st.text_input("Schedule shorthand", key="cfg.schedule.shorthand",
                          help="e.g. R14B10: 14 rounds in all = MRT + Sobol + 12 BO rounds of 10")
        with b:
            st.write("")
            st.button("Copy into the table", key="sched_copy", on_click=_apply_shorthand,
                      help="start the round-by-round table from this shorthand")
        if st.session_state.get("sched_shorthand_problem"):
            st.error(st.session_state["sched_shorthand_problem"])
    else:
        base = st.session_state.get(SCHED_BASE)
        if base is None:
            set_schedule_table([10] * 12)
            base = st.session_state[SCHED_BASE]
        edited = st.data_editor(
            base, key=f"sched_editor_{st.session_state.get(SCHED_VERSION, 0)}", num_rows="dynamic",
            column_config={"participants": st.column_config.NumberColumn(
                "participants", help="participants of this BO round (one parameter vector each)", step=1)},
            hide_index=False)  # the index is the round number (round 0 the MRT, round 1 Sobol, BO from round 2)
        sizes = [None if pd.isna(v) else int(v) for v in edited["participants"].tolist()]
        st.session_state[SCHED_ROWS] = sizes
        st.session_state[SCHED_DRAWN] = True
        st.caption(f"{len(sizes)} BO rounds; add or delete rows to change their number.")


FORM_TAB_KEY = "design.form_tab"  # the open tab of the form (its label), kept in the session like the form's values


def _method_tab() -> None:
    P = PolicyConfig.model_fields
    c1, c2, c3 = st.columns(3)
    with c1:
        st.selectbox("Method", list(METHOD_NAMES), key="cfg.optimiser.method", help=methods_help(),
                     format_func=lambda m: get_method(m).display)
        _widget("cfg.name", "name", StudyConfig.model_fields["name"])
    with c2:
        st.selectbox("Parameter space", list(SPACES), key="cfg.policy.space",
                     format_func=lambda s: f"{s}: {SPACE_HELP[s]}", help="the xTS parameters BO searches")
        st.selectbox("Prior mode", ["fixed", "update"], key="cfg.policy.prior_mode", help=PRIOR_MODE_HELP)
    with c3:
        _widget("cfg.seed", "seed", StudyConfig.model_fields["seed"])
        st.number_input("Repetitions", key="cfg.repetitions", step=1,
                        help="independent simulated studies; repetition 0 runs round by round for the charts")
    c1, c2 = st.columns(2)
    with c1:
        _widget("cfg.policy.beta_bounds", "beta_bounds", P["beta_bounds"])
    with c2:
        _widget("cfg.policy.sigma_bounds", "sigma_bounds", P["sigma_bounds"],
                disabled=st.session_state.get("cfg.policy.space") == "beta")


def _dynamics_tab() -> None:
    st.multiselect("Observed features (in this order)", list(FEATURE_NAMES), key="cfg.dynamics.observed_features",
                   format_func=lambda f: f"{f} - {get_feature(f).label}",
                   help="what the policy sees each day; the order is the feature order. The paper uses C, H, D")
    stochastic = st.session_state.get("cfg.dynamics.variant") == "stochastic"
    _fields(DynamicsConfig, "cfg.dynamics", skip=("observed_features",),
            disabled={k: not stochastic for k in ("stochastic_kind", "stochastic_width",
                                                  "stochastic_concentration", "step_noise_sd")})


def _prior_tab() -> None:
    _fields(PolicyConfig, "cfg.policy", skip=("space", "beta_bounds", "sigma_bounds", "prior_mode",
                                             "mrt_action_probabilities"))
    key = "cfg.policy.mrt_action_probabilities"
    st.checkbox("Custom MRT randomisation", key=key + ".on",
                help="probabilities of the 4 actions in the MRT round (else uniform 0.25 each)")
    cols = st.columns(4)
    for a, col in enumerate(cols):
        with col:
            st.number_input(f"P(action {a})", key=f"{key}.{a}", format="%g",
                            disabled=not st.session_state.get(key + ".on"))


def _optimiser_tab() -> None:
    st.caption("Acquisition and GP settings of the BO methods (ignored by the TS and deep-RL baselines).")
    _fields(OptimiserConfig, "cfg.optimiser", skip=("method",))
    st.markdown("**TuRBO trust region**")
    _fields(TrustRegionConfig, "cfg.optimiser.trust_region")
    st.markdown("**GP hyper-priors**")
    _fields(GPConfig, "cfg.optimiser.gp")
    for key, settings in SETTINGS_SECTIONS.items():  # each method's own settings, under its title
        users = ", ".join(m.name for m in METHODS if m.settings_key == key)
        st.markdown(f"**{settings.title or key}** (methods {users} only)")
        _fields(settings, f"cfg.optimiser.{key}")


def _baselines_tab() -> None:
    st.caption("Hyperparameters of the deep-RL baselines (used only by the methods reinforce, ppo and dqn).")
    for name, info in BaselinesConfig.model_fields.items():
        st.markdown(f"**{name.upper() if name != 'reinforce' else 'REINFORCE'}**")
        _fields(info.annotation, f"cfg.baselines.{name}")


FORM_TAB_DRAW = {"Method & parameters": _method_tab, "Schedule": _schedule_tab, "Dynamics": _dynamics_tab,
                 "Prior & sampler": _prior_tab, "Optimiser": _optimiser_tab, "Deep-RL baselines": _baselines_tab}
FORM_TABS = tuple(FORM_TAB_DRAW)  # the tabs' labels, in order


def render_form() -> None:
    """Draw the form (the preset picker is drawn by the page).

    Only the open tab's widgets are drawn (a click on another tab reruns the page): the values of the
    others are kept by ``state.keep_widget_state`` as they are across page switches, and the design is
    read from the session, not from drawn widgets. The page is then about a third of the elements, and
    each rerun costs the browser about half as much.
    """
    tabs = dict(zip(FORM_TABS, st.tabs(list(FORM_TABS), key=FORM_TAB_KEY, on_change="rerun"), strict=True))
    if not tabs["Schedule"].open and st.session_state.pop(SCHED_DRAWN, False):
        refresh_schedule_table()  # the table editor left: its edits go into the table it restarts from
    for label, tab in tabs.items():
        if tab.open:
            with tab:
                FORM_TAB_DRAW[label]()
