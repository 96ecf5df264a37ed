"""A BO strategy is one object: everything a BO method decides about a round, in one place.

A :class:`BOStrategy` (in the style of BoTorch's acquisition classes and Ax's generation steps as
data) holds what a method changes about the paper's BO round: the GP noise prior, the trust
region's centre and the acquisition's incumbent, the split of the batch, whether the trust region
may restart, the proposal itself, which section of ``OptimiserConfig`` holds its settings (the
section's class and defaults sit beside the method's ``MethodSpec``; the result cache keys a run on
it for the methods that read it), and what it adds to the round's record (``RoundPlan.details``,
stored with the round) and to the dashboard's explanation of the round (:meth:`BOStrategy.explain`). The study core
(:meth:`bots_engine.study.core.Study._propose`) keeps only the phase switch: MRT, Sobol, then
``strategy.propose_round(ctx)`` on a :class:`ProposalContext`.

Strategies live one per file in ``optimisation/strategies/`` and are found by their key - the
``proposer`` a method's spec names (``bots_engine.methods``) - so adding one is its file, its
``MethodSpec`` and its test. A strategy defined elsewhere (a notebook, a test) is added with
:func:`register_strategy`.

Shapes: ``n`` evaluated points, ``d`` parameters, ``q`` participants in the round; points are on
the unit cube ``[0, 1]^d``.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any, ClassVar, cast

import numpy as np
import torch
from botorch.models import SingleTaskGP

from ..config import OptimiserConfig
from ..methods import MethodSettings
from .gp import posterior_mean_sd
from .turbo import TrustRegionState, trust_region_bounds


@dataclass(frozen=True)
class BatchSplit:
    """How a round's batch is split: ``exploit`` participants at the posterior-mean maximiser, ``explore`` by acquisition."""

    exploit: int
    explore: int
    remaining_share: float  # BO participants left after this round / all BO participants

    @property
    def size(self) -> int:
        return self.exploit + self.explore

    def to_dict(self) -> dict:
        return {"exploit": self.exploit, "explore": self.explore, "remaining_share": self.remaining_share}


@dataclass(frozen=True)
class ProposalContext:
    """What a strategy may read to propose one BO round.

    ``X`` ``(n, d)`` the evaluated points, ``Y`` ``(n,)`` their participants' returns, ``model`` the
    GP fitted to them (BoTorch ``SingleTaskGP``), ``lengthscales`` ``(d,)`` its ARD lengthscales;
    ``round_index`` the round (2 is the first BO round), ``size`` its participants ``q``;
    ``bo_round_sizes`` the participants of every BO round of the schedule (rounds 2..R-1);
    ``trust_region`` the TuRBO state (None for a method without one, or before the Sobol round has
    set it up); ``seed`` the round's seed (stream 0).
    """

    round_index: int
    size: int
    X: np.ndarray
    Y: np.ndarray
    model: SingleTaskGP
    lengthscales: np.ndarray
    optimiser: OptimiserConfig
    bo_round_sizes: tuple[int, ...]
    seed: int
    trust_region: TrustRegionState | None = None
    use_trust_region: bool = True

    @property
    def bo_index(self) -> int:
        """0-based index of this round among the BO rounds."""
        return self.round_index - 2


CORE_RECORD_KEYS = frozenset({"round_index", "phase", "size", "first_slot", "prior", "beta", "noise_sd", "unit",
                              "values", "action_probabilities", "trust_region", "gp", "ask_seconds"})
"""Keys of a stored round proposal that belong to every method; a strategy's details use other names."""


@dataclass
class RoundPlan:
    """What a strategy proposed for a round: the points ``(q, d)`` and how it got there.

    ``details``: what the strategy adds to the round's record - JSON-ready values under names of
    its own (not :data:`CORE_RECORD_KEYS`), stored with the proposal and shown by :meth:`BOStrategy.explain`.
    """

    unit: np.ndarray
    center: np.ndarray | None = None  # (d,) the trust region's centre
    region: tuple[np.ndarray, np.ndarray] | None = None  # lower, upper (d,) of the box searched; None: the cube
    split: BatchSplit | None = None
    details: dict[str, Any] = field(default_factory=dict)


class BOStrategy:
    """The paper's BO round; subclasses change what their method changes (see the module docstring)."""

    key: ClassVar[str] = ""
    settings_key: ClassVar[str | None] = None  # the section of OptimiserConfig this strategy reads, if any
    explanation: ClassVar[str] = ""  # a caption under its rounds' details in the dashboard (Markdown)

    def settings(self, optimiser: OptimiserConfig) -> MethodSettings:
        """This strategy's own settings section of ``optimiser`` (its ``settings_key``)."""
        if self.settings_key is None:
            raise KeyError(f"strategy {self.key!r} has no settings section")
        return optimiser.method_settings(self.settings_key)

    # ------------------------------------------------------------------ the GP
    def noise_prior(self, optimiser: OptimiserConfig) -> tuple[float, float] | None:
        """A Gamma prior (concentration, rate) on the GP noise variance, or None (the paper's GP)."""
        return None

    # ------------------------------------------------------------------ centre, incumbent, split
    def centre_by_mean(self, optimiser: OptimiserConfig) -> bool:
        return optimiser.trust_region.center == "best_posterior_mean"

    def incumbent_by_mean(self, optimiser: OptimiserConfig) -> bool:
        return optimiser.best_f == "posterior_mean"

    def split(self, ctx: ProposalContext) -> BatchSplit | None:
        """How the batch is divided between exploiting and exploring participants (None: no split)."""
        return None

    def allow_restart(self, optimiser: OptimiserConfig, rounds_left: int) -> bool:
        """Whether the trust region may restart when ``rounds_left`` rounds remain after this one."""
        return True

    # ------------------------------------------------------------------ the round's record
    def details(self, ctx: ProposalContext, split: BatchSplit | None) -> dict[str, Any]:
        """What this strategy adds to the round's stored record (JSON-ready; empty: nothing)."""
        return {} if split is None else {"split": split.to_dict()}

    def explain(self, details: dict[str, Any]) -> dict[str, Any]:
        """Columns this strategy adds to a round's row in the dashboard's trust-region table, from its ``details``."""
        split = details.get("split")
        return {} if not isinstance(split, dict) else {"exploit": split.get("exploit"), "explore": split.get("explore")}

    # ------------------------------------------------------------------ the proposal
    def propose(self, ctx: ProposalContext, lower: np.ndarray, upper: np.ndarray, center: np.ndarray | None,
                incumbent: np.ndarray, split: BatchSplit | None) -> np.ndarray:
        """``ctx.size`` points ``(q, d)`` in ``[lower, upper]`` (the trust region or the cube)."""
        raise NotImplementedError

    def propose_round(self, ctx: ProposalContext) -> RoundPlan:
        """The round's points: centre and incumbent, the split, the trust-region box, then :meth:`propose`."""
        opt = ctx.optimiser
        by_mean, inc_by_mean = self.centre_by_mean(opt), self.incumbent_by_mean(opt)
        gp_mean = posterior_mean_sd(ctx.model, ctx.X)[0] if by_mean or inc_by_mean else None
        center = ctx.X[int(np.argmax(cast(np.ndarray, gp_mean) if by_mean else ctx.Y))]  # gp_mean is set when used
        incumbent = cast(np.ndarray, gp_mean) if inc_by_mean else ctx.Y
        split = self.split(ctx)
        region = None
        if ctx.use_trust_region and ctx.trust_region is not None:
            region = trust_region_bounds(center, ctx.lengthscales, ctx.trust_region.length)
        unit = self.propose_in(ctx, region, center, incumbent, split)
        details = self.details(ctx, split)
        if CORE_RECORD_KEYS & set(details):
            raise ValueError(f"strategy {self.key!r} names its details {sorted(CORE_RECORD_KEYS & set(details))}, "
                             "which every round's record uses already")
        return RoundPlan(unit, center, region, split, details)

    def propose_in(self, ctx: ProposalContext, region: tuple[np.ndarray, np.ndarray] | None,
                   center: np.ndarray | None, incumbent: np.ndarray, split: BatchSplit | None = None) -> np.ndarray:
        """:meth:`propose` in ``region`` (None: the whole cube), the global torch seed set to the round's seed."""
        dim = ctx.X.shape[1]
        lower, upper = region if region is not None else (np.zeros(dim), np.ones(dim))
        torch.manual_seed(ctx.seed)
        return self.propose(ctx, lower, upper, center, incumbent, split)


_STRATEGIES: dict[str, BOStrategy] = {}


def register_strategy(strategy: BOStrategy) -> BOStrategy:
    """Make ``strategy`` known by its key (a method's ``proposer``); returns it (usable as a class decorator's tail)."""
    if not strategy.key:
        raise ValueError("a strategy needs a key")
    _STRATEGIES[strategy.key] = strategy
    return strategy


def get_strategy(key: str) -> BOStrategy:
    """The strategy with this key: registered, else the module ``optimisation/strategies/<key>.py`` (its ``STRATEGY``)."""
    if key not in _STRATEGIES:
        try:
            module = importlib.import_module(f"{__package__}.strategies.{key}")
        except ModuleNotFoundError:
            raise ValueError(f"unknown BO strategy {key!r}: no optimisation/strategies/{key}.py and none registered") \
                from None
        register_strategy(module.STRATEGY)
    return _STRATEGIES[key]
