"""The registry of study methods: one :class:`MethodSpec` per method the engine runs.

Every place that depends on the method - the config's allowed values, the CLI's ``--method``
choices, the study core's round phases and priors, the proposer of a BO round, the agent of a
deep-RL baseline, the dashboard's selectboxes and the method page - reads the spec here instead
of comparing strings. Adding a method is one entry in :data:`METHODS` plus its BO strategy (its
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

from dataclasses import dataclass
from typing import Literal

Family = Literal["sobol", "bots", "ts", "rl"]
FAMILY_LABELS: dict[str, str] = {"sobol": "quasi-random search", "bots": "BOTS (Bayesian optimisation of xTS)",
                                 "ts": "standard Thompson sampling", "rl": "deep reinforcement learning"}


@dataclass(frozen=True)
class MethodSpec:
    """What the engine needs to know of one method.

    ``proposer`` names the batch proposer of the ``sobol`` and ``bots`` families, ``agent`` the
    agent class of the ``rl`` family; ``prior_mode`` is set where a method fixes the xTS prior
    mode itself (the TS baselines); ``paper`` is False for the modern variants reported beside the
    paper's methods.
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
        return self.proposer in ("budget", "budget_ucb")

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
               "off (not the paper's method)", proposer="budget", trust_region=True, paper=False),
    MethodSpec("turbo-pts", "bots", "TuRBO(pathTS)",
               "batch Thompson sampling in the TuRBO trust region with pathwise posterior samples: each participant "
               "gets the maximiser of its own GP sample path (not the paper's method)", proposer="pathwise_ts",
               trust_region=True, paper=False),
    MethodSpec("bots-ucb", "bots", "BOTS-UCB",
               "budget-aware qUCB in the trust region: the exploration weight shrinks with the participants left, the "
               "last round exploits the GP mean (not the paper's method)", proposer="budget_ucb", trust_region=True,
               paper=False),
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


def register_method(spec: MethodSpec) -> MethodSpec:
    """Add a method defined outside this file (a notebook, a plug-in, a test) under its name; returns it.

    The config accepts it from then on (``optimiser.method``); a BO method's ``proposer`` names its
    strategy (``optimisation.strategy.register_strategy`` or ``optimisation/strategies/<key>.py``).
    The built-in :data:`METHODS` (and the CLI's choices) stay as they are.
    """
    if spec.name in _BY_NAME and _BY_NAME[spec.name] != spec:
        raise ValueError(f"a method named {spec.name!r} exists already")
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
