"""The registry of study methods: one :class:`MethodSpec` per method the engine runs.

Every place that depends on the method - the config's allowed values, the CLI's ``--method``
choices, the study core's round phases and priors, the proposer of a BO round, the agent of a
deep-RL baseline, the dashboard's selectboxes and the method page - reads the spec here instead
of comparing strings. Adding a method is one entry in :data:`METHODS` (with its
:class:`MethodSettings` class beside it, if it has settings of its own) plus its BO strategy (its
``proposer`` is the key of a file ``optimisation/strategies/<key>.py``, see
``optimisation.strategy``) or agent (a key of ``baselines.rl_study.AGENTS``); the tests check that
every entry has both its label and help text and that its key resolves. :func:`register_method`
adds one from outside the package.

Families:

* ``sobol`` - quasi-random search: proposes parameters from round 1 on without a GP;
* ``bots``  - batch Bayesian optimisation over the xTS parameters (GP + acquisition);
* ``ts``    - standard Thompson sampling (all biases 0) with the MRT prior fixed or refitted;
* ``rl``    - deep-RL baselines that learn a policy network within and between rounds (simulation
  only: they have no ask/tell form for a real study).

This module sits at the bottom of the engine's layers with the config: it imports nothing of
the engine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

Family = Literal["sobol", "bots", "ts", "rl"]


class MethodSettings(BaseModel):
    """A method's own settings: one section ``[optimiser.<key>]`` of the config, validated like the rest.

    Subclass it beside the method's :class:`MethodSpec` (``settings=`` and ``settings_key=``); the
    config then holds the section with its defaults (``config.OptimiserConfig``), the result cache
    keys a run on it only for the methods that read it, and the dashboard's Optimiser tab shows its
    fields under ``title``.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, validate_default=True)
    title: ClassVar[str] = ""  # the heading of the section in the dashboard's form


class BudgetAwareConfig(MethodSettings):
    """The budget-aware BOTS methods ``bots-budget`` and ``bots-ucb`` (docs/method.md §4b); the paper's methods ignore it."""

    title: ClassVar[str] = "Budget-aware BOTS"

    explore_power: float = Field(3.0, ge=0.0, le=10.0, description="a round explores (BO participants left after it / "
                                 "all BO participants) ** explore_power of its batch; the rest get the GP-mean maximiser")
    min_restart_rounds: int = Field(3, ge=0, le=100_000, description="the trust region restarts only when at least this "
                                    "many rounds remain to use it")
    noise_prior: bool = Field(True, description="put a Gamma prior on the GP noise variance (false: the paper's "
                              "unregularised noise, floored at 1e-6)")
    noise_prior_gamma: tuple[float, float] = Field((1.1, 0.05), description="Gamma(concentration, rate) of that "
                                                   "prior, on the noise variance in standardised units")
    ucb_beta: float = Field(2.0, ge=0.0, le=100.0, description="bots-ucb: the qUCB exploration weight, scaled by "
                            "(BO participants left after the round / all of them) ** explore_power")

    @field_validator("noise_prior_gamma")
    @classmethod
    def _gamma(cls, v: tuple[float, float]) -> tuple[float, float]:
        if any(not (math.isfinite(x) and 0 < x <= 1e6) for x in v):
            raise ValueError(f"Gamma parameters must be in (0, 1e6], got {list(v)}")
        return v
FAMILY_LABELS: dict[str, str] = {"sobol": "quasi-random search", "bots": "BOTS (Bayesian optimisation of xTS)",
                                 "ts": "standard Thompson sampling", "rl": "deep reinforcement learning"}


@dataclass(frozen=True)
class MethodSpec:
    """What the engine needs to know of one method.

    ``proposer`` names the batch proposer of the ``sobol`` and ``bots`` families, ``agent`` the
    agent class of the ``rl`` family; ``prior_mode`` is set where a method fixes the xTS prior
    mode itself (the TS baselines); ``paper`` is False for the modern variants reported beside the
    paper's methods. A method with settings of its own names their :class:`MethodSettings` class and
    the config section that holds them (``settings_key``; methods may share one, as ``bots-budget``
    and ``bots-ucb`` do).
    """

    name: str
    family: Family
    label: str
    help: str
    proposer: str | None = None
    agent: str | None = None
    trust_region: bool = False
    prior_mode: Literal["fixed", "update"] | None = None
    paper: bool = True
    settings: type[MethodSettings] | None = None
    settings_key: str | None = None

    @property
    def searches_space(self) -> bool:
        """Sobol and BO methods search the xTS parameter space; TS and deep RL do not."""
        return self.family in ("sobol", "bots")

    @property
    def fits_gp(self) -> bool:
        """BO rounds fit the GP to propose; Sobol search does not."""
        return self.family == "bots"

    @property
    def budget_aware(self) -> bool:
        """The method reads ``optimiser.budget_aware``: the batch split, the restart rule and the GP noise prior."""
        return self.settings_key == "budget_aware"

    @property
    def real_study(self) -> bool:
        """The method has an ask/tell form, so a real study can run it round by round."""
        return self.family != "rl"

    @property
    def display(self) -> str:
        """``"TuRBO(qEI) (turbo-qei)"``: the label and the name to type."""
        return f"{self.label} ({self.name})"


METHODS: tuple[MethodSpec, ...] = (
    MethodSpec("sobol", "sobol", "Sobol", "quasi-random search: every round continues one scrambled Sobol sequence",
               proposer="sobol"),
    MethodSpec("bo-qei", "bots", "BO(qEI)", "global batch BO: q-expected improvement over the whole parameter cube",
               proposer="qei"),
    MethodSpec("turbo-qei", "bots", "TuRBO(qEI)",
               "the paper's BOTS: q-expected improvement inside a TuRBO trust region", proposer="qei",
               trust_region=True),
    MethodSpec("turbo-ts", "bots", "TuRBO(TS)",
               "TuRBO with the batch picked by Thompson sampling from the GP on candidates in the region",
               proposer="thompson", trust_region=True),
    MethodSpec("turbo-qlognei", "bots", "TuRBO(qLogNEI)",
               "a modern noise-aware variant: q-log noisy expected improvement in the trust region (reported beside "
               "the paper's methods, never in their place)", proposer="qlognei", trust_region=True, paper=False),
    MethodSpec("bots-budget", "bots", "BOTS-Budget",
               "budget-aware BOTS: each round gives a shrinking share of its participants qEI exploration in the "
               "trust region and the rest the GP-mean maximiser; the last round exploits, no restart that cannot pay "
               "off (not the paper's method)", proposer="budget", trust_region=True, paper=False,
               settings=BudgetAwareConfig, settings_key="budget_aware"),
    MethodSpec("turbo-pts", "bots", "TuRBO(pathTS)",
               "batch Thompson sampling in the TuRBO trust region with pathwise posterior samples: each participant "
               "gets the maximiser of its own GP sample path (not the paper's method)", proposer="pathwise_ts",
               trust_region=True, paper=False),
    MethodSpec("bots-ucb", "bots", "BOTS-UCB",
               "budget-aware qUCB in the trust region: the exploration weight shrinks with the participants left, the "
               "last round exploits the GP mean (not the paper's method)", proposer="budget_ucb", trust_region=True,
               paper=False, settings=BudgetAwareConfig, settings_key="budget_aware"),
    MethodSpec("ts-fixed", "ts", "TS(Fixed)", "standard Thompson sampling (all biases 0) with the MRT prior for "
               "every later round", prior_mode="fixed"),
    MethodSpec("ts-update", "ts", "TS(Update)", "standard Thompson sampling (all biases 0), its prior refitted "
               "to all data before each round", prior_mode="update"),
    MethodSpec("reinforce", "rl", "REINFORCE", "deep RL: policy gradient with one update per round (simulation only)",
               agent="reinforce"),
    MethodSpec("ppo", "rl", "PPO", "deep RL: proximal policy optimisation, an update every 20 days (simulation only)",
               agent="ppo"),
    MethodSpec("dqn", "rl", "DQN", "deep RL: deep Q-network with replay, an update every day (simulation only)",
               agent="dqn"),
)

_BY_NAME: dict[str, MethodSpec] = {m.name: m for m in METHODS}
METHOD_NAMES: tuple[str, ...] = tuple(_BY_NAME)


def _sections(specs) -> dict[str, type[MethodSettings]]:
    out: dict[str, type[MethodSettings]] = {}
    for m in specs:
        if (m.settings is None) != (m.settings_key is None):
            raise ValueError(f"method {m.name!r}: settings and settings_key go together")
        if m.settings is None or m.settings_key is None:
            continue
        if not m.settings_key.isidentifier():
            raise ValueError(f"method {m.name!r}: settings_key {m.settings_key!r} is not a name")
        if out.get(m.settings_key, m.settings) is not m.settings:
            raise ValueError(f"methods share the settings section {m.settings_key!r} with different classes")
        out[m.settings_key] = m.settings
    return out


SETTINGS_SECTIONS: dict[str, type[MethodSettings]] = _sections(METHODS)
"""``[optimiser.<key>]`` sections of the built-in methods' own settings, by key (the config's fields)."""


def register_method(spec: MethodSpec) -> MethodSpec:
    """Add a method defined outside this file (a notebook, a plug-in, a test) under its name; returns it.

    The config accepts it from then on (``optimiser.method``); a BO method's ``proposer`` names its
    strategy (``optimisation.strategy.register_strategy`` or ``optimisation/strategies/<key>.py``).
    The built-in :data:`METHODS` (and the CLI's choices) stay as they are.
    """
    if spec.name in _BY_NAME and _BY_NAME[spec.name] != spec:
        raise ValueError(f"a method named {spec.name!r} exists already")
    if spec.settings_key is not None and SETTINGS_SECTIONS.get(spec.settings_key) is not spec.settings:
        raise ValueError(f"method {spec.name!r}: a method registered at run time can read a settings section of a "
                         f"built-in method ({', '.join(SETTINGS_SECTIONS) or 'none'}), not add one - the config's "
                         f"sections are fixed when bots_engine.config is imported; add its MethodSpec to METHODS")
    _BY_NAME[spec.name] = spec
    return spec


def get_method(name: str) -> MethodSpec:
    """The spec of method ``name``; ``ValueError`` naming the allowed methods for an unknown one."""
    try:
        return _BY_NAME[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown method {name!r}; allowed: {', '.join(METHOD_NAMES)}") from None


def method_names(*families: Family) -> tuple[str, ...]:
    """Names of the methods of the given families (all methods when none is given), in registry order."""
    return tuple(m.name for m in METHODS if not families or m.family in families)


def methods_help() -> str:
    """One line per method, ``name: help``, for the CLI and the dashboard."""
    return "; ".join(f"{m.name}: {m.help}" for m in METHODS)
