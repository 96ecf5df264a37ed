"""The ask/tell core of a BOTS study (docs/method.md §2-6), shaped after Ax's ask/tell loop.

A study is a sequence of rounds: round 0 is the MRT, round 1 the Sobol batch, every later round a
BO batch (or, for the ``ts-fixed`` / ``ts-update`` baselines, a plain TS round with all biases 0).

    study = Study(config)
    while not study.done:
        proposal = study.ask()          # next cohort: slots, phase, parameter values, prior
        outcome = ...                   # run the cohort (simulated or a real study)
        study.tell(outcome)             # update priors, GP data and the trust region

``ask`` is idempotent until ``tell``; all randomness of round ``i`` comes from
``(seed, repetition, i)``, so a study is reproducible bit for bit wherever and whenever its rounds
run. The GP is refit at every BO round's ``ask``. The whole state is plain arrays and
dataclasses (:meth:`Study.state_dict` / :meth:`Study.from_state_dict`) so that it can be stored
between rounds of a real study.

Choices where the paper is silent: the prior regressions (MRT, TS(Update)) use
``policy.reward_noise_sd`` as the noise sd and learn from every observed participant-day (the day
a participant disengages has no observed reward and is not used); the recommended parameters are
the evaluated point with the highest GP posterior mean.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
import torch

from ..common import SeedStream
from ..config import NUM_ACTIONS, StudyConfig, effective_prior_mode
from ..methods import MethodSpec, get_method
from ..numerics import with_engine_threads
from ..optimisation.acquisition import no_signal, sobol_points
from ..optimisation.gp import GPSnapshot, fit_gp, posterior_mean_sd, snapshot
from ..optimisation.interval import ReturnInterval, recommendation_interval
from ..optimisation.space import ParameterSpace, make_space
from ..optimisation.strategy import BOStrategy, ProposalContext, get_strategy
from ..optimisation.turbo import TrustRegionState, init_trust_region, update_trust_region
from ..policy.thompson import GaussianPrior, fit_linear_prior

PHASE_MRT, PHASE_SOBOL, PHASE_BO, PHASE_TS = "mrt", "sobol", "bo", "ts"
PHASE_RL = "rl"  # a round of a deep-RL baseline (bots_engine.baselines.rl_study)
INTERVAL_STREAM = SeedStream.INTERVAL  # seed stream of the recommendation's interval bootstrap


def round_seed(seed: int, repetition: int, round_index: int, stream: int) -> int:
    """A 32-bit seed for one (study seed, repetition, round, stream); ``stream`` is a :class:`~bots_engine.common.SeedStream`."""
    return int(np.random.SeedSequence([seed, repetition, round_index, stream]).generate_state(1)[0])


def round_phase(spec: MethodSpec, round_index: int) -> str:
    """The phase of round ``round_index`` under a method: ``mrt`` (round 0), ``sobol`` (round 1), ``bo``, ``ts`` or ``rl``."""
    if spec.family == "rl":
        return PHASE_RL
    if round_index == 0:
        return PHASE_MRT
    if spec.family == "ts":
        return PHASE_TS
    return PHASE_SOBOL if round_index == 1 else PHASE_BO


@dataclass
class TrustRegionView:
    """The trust region used for one round: state, centre and box, on the cube and in parameter units."""

    state: TrustRegionState
    center_unit: np.ndarray
    lower_unit: np.ndarray
    upper_unit: np.ndarray
    center: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    def to_dict(self) -> dict:
        return {"state": self.state.to_dict(), **{k: getattr(self, k).tolist() for k in
                ("center_unit", "lower_unit", "upper_unit", "center", "lower", "upper")}}


@dataclass
class RoundProposal:
    """What ``ask`` returns: everything needed to run one round's cohort."""

    round_index: int
    phase: str
    size: int
    first_slot: int
    prior: GaussianPrior | None  # None for deep-RL baseline rounds
    beta: np.ndarray  # (B, 4)
    noise_sd: np.ndarray  # (B, 4)
    unit: np.ndarray | None = None  # (B, d) BO/Sobol points on the cube
    values: np.ndarray | None = None  # (B, d) in parameter units
    action_probabilities: np.ndarray | None = None  # MRT randomisation
    trust_region: TrustRegionView | None = None
    gp: GPSnapshot | None = None
    ask_seconds: float = 0.0
    details: dict[str, Any] = field(default_factory=dict)  # what the method's strategy adds to the record

    @property
    def slots(self) -> np.ndarray:
        return np.arange(self.first_slot, self.first_slot + self.size)

    def assignments(self) -> list[dict]:
        """One dict per participant slot: slot, round, phase, and the per-action beta / sigma the phone app runs."""
        rows = []
        for b, slot in enumerate(self.slots):
            row = {"slot": int(slot), "round": self.round_index, "phase": self.phase}
            row.update({f"beta_{a}": float(self.beta[b, a]) for a in range(NUM_ACTIONS)})
            row.update({f"sigma_{a}": float(self.noise_sd[b, a]) for a in range(NUM_ACTIONS)})
            rows.append(row)
        return rows


@dataclass
class RoundOutcome:
    """What ``tell`` takes: per-participant returns and the round's observed participant-days."""

    returns: np.ndarray  # (B,)
    features: np.ndarray  # (k, F) feature vectors [1, obs]
    actions: np.ndarray  # (k,)
    rewards: np.ndarray  # (k,)

    @classmethod
    def from_trajectory(cls, traj) -> "RoundOutcome":
        f, a, r = traj.learning_data()
        return cls(returns=traj.returns, features=f, actions=a, rewards=r)


@dataclass
class Recommendation:
    """The parameters a designer would deploy: the evaluated point with the highest GP posterior mean.

    ``gp_mean`` / ``gp_sd`` are the methods' GP at that point (its own view; its sd is no interval
    of the mean return - see :meth:`Study.recommendation_interval`); ``point`` indexes ``Study.X``.
    """

    values: np.ndarray
    unit: np.ndarray | None
    gp_mean: float | None
    gp_sd: float | None
    prior: GaussianPrior
    beta: np.ndarray
    noise_sd: np.ndarray
    point: int | None = None


@dataclass
class _RoundRecord:
    phase: str
    size: int


class Study:
    """Ask/tell state machine of one study (one repetition)."""

    def __init__(self, config: StudyConfig, repetition: int = 0):
        self.config = config
        self.repetition = int(repetition)
        self.space: ParameterSpace = make_space(config.policy)
        self.method = config.optimiser.method
        self.spec: MethodSpec = get_method(self.method)
        self.round_index = 0
        self.X = np.zeros((0, self.space.dim))
        self.Y = np.zeros(0)
        F = config.num_features
        self.data_features = np.zeros((0, F))
        self.data_actions = np.zeros(0, dtype=np.int64)
        self.data_rewards = np.zeros(0)
        self.mrt_prior: GaussianPrior | None = None
        self.trust_region: TrustRegionState | None = None
        self.rounds: list[_RoundRecord] = []
        self._pending: RoundProposal | None = None

    # ------------------------------------------------------------------ properties
    @property
    def done(self) -> bool:
        return self.round_index >= self.config.schedule.num_rounds

    @property
    def participants_used(self) -> int:
        return sum(r.size for r in self.rounds)

    @property
    def strategy(self) -> BOStrategy | None:
        """The BO strategy of a BO method (:mod:`bots_engine.optimisation.strategy`), else None."""
        return get_strategy(cast(str, self.spec.proposer)) if self.spec.fits_gp else None  # a GP method names one

    @property
    def gp_noise_prior(self) -> tuple[float, float] | None:
        """The Gamma prior on the GP noise of this method's strategy, else None (the paper)."""
        strategy = self.strategy
        return None if strategy is None else strategy.noise_prior(self.config.optimiser)

    @property
    def prior_mode(self) -> str:
        """``fixed`` or ``update``: the method's own (the TS baselines) or else the configured one."""
        return effective_prior_mode(self.config)

    def phase_of(self, round_index: int) -> str:
        return round_phase(self.spec, round_index)

    # ------------------------------------------------------------------ priors
    def broad_prior(self) -> GaussianPrior:
        p = self.config.policy
        return GaussianPrior.broad(NUM_ACTIONS, self.config.num_features, p.prior_mean, p.prior_variance)

    def current_prior(self) -> GaussianPrior:
        """The prior the next round's participants start from."""
        if self.round_index == 0:
            return self.broad_prior()
        if self.prior_mode == "update":
            return fit_linear_prior(self.data_features, self.data_actions, self.data_rewards, self.broad_prior(),
                                    self.config.policy.reward_noise_sd)
        return cast(GaussianPrior, self.mrt_prior)  # set by the MRT round (round 0)

    # ------------------------------------------------------------------ ask
    @with_engine_threads
    def ask(self) -> RoundProposal:
        if self.done:
            raise RuntimeError("the study is complete; there is no next round")
        if not self.spec.real_study:
            raise ValueError(f"{self.method!r} is a simulated deep-RL baseline that learns within rounds; it has no "
                             "ask/tell study - run it with bots_engine.simulation.iterate_study")
        if self._pending is None:
            t0 = time.perf_counter()
            self._pending = self._propose()
            self._pending.ask_seconds = time.perf_counter() - t0
        return self._pending

    def _propose(self) -> RoundProposal:
        i = self.round_index
        size = self.config.schedule.round_sizes[i]
        phase = self.phase_of(i)
        prior = self.current_prior()
        common: dict[str, Any] = dict(round_index=i, phase=phase, size=size, first_slot=self.participants_used, prior=prior)
        if phase == PHASE_MRT:
            probs: tuple[float, ...] | np.ndarray | None = self.config.policy.mrt_action_probabilities
            probs = np.full(NUM_ACTIONS, 1.0 / NUM_ACTIONS) if probs is None else np.asarray(probs, dtype=float)
            return RoundProposal(**common, beta=np.zeros((size, NUM_ACTIONS)),
                                 noise_sd=np.full((size, NUM_ACTIONS), self.config.policy.reward_noise_sd),
                                 action_probabilities=probs)
        if phase == PHASE_TS:
            return RoundProposal(**common, beta=np.zeros((size, NUM_ACTIONS)),
                                 noise_sd=np.full((size, NUM_ACTIONS), self.config.policy.reward_noise_sd))
        seed = round_seed(self.config.seed, self.repetition, i, SeedStream.ASK)
        torch.manual_seed(seed)
        gp_snap, region_view, details = None, None, {}
        if phase == PHASE_SOBOL or not self.spec.fits_gp or no_signal(self.Y):
            # the Sobol baseline continues round 1's scrambled sequence rather than restarting it; so does
            # a BO round while every return so far is the same (a flat GP cannot say where to look)
            start = self.X.shape[0]
            sobol_seed = round_seed(self.config.seed, self.repetition, 1, SeedStream.ASK)
            unit = sobol_points(start + size, self.space.dim, sobol_seed)[start:]
        else:
            opt = self.config.optimiser
            model = fit_gp(self.X, self.Y, opt.gp, noise_prior=self.gp_noise_prior)
            gp_snap = snapshot(model, self.X, self.Y)
            ctx = ProposalContext(round_index=i, size=size, X=self.X, Y=self.Y, model=model,
                                  lengthscales=gp_snap.lengthscales, optimiser=opt,
                                  bo_round_sizes=tuple(self.config.schedule.round_sizes[2:]), seed=seed,
                                  trust_region=self.trust_region,
                                  use_trust_region=not (opt.first_bo_round_global and i == 2))
            plan = cast(BOStrategy, self.strategy).propose_round(ctx)  # fits_gp: the method has a strategy
            unit, details = plan.unit, plan.details
            if plan.region is not None:
                lo, hi = plan.region
                center = cast(np.ndarray, plan.center)  # a plan with a region has its centre
                region_view = TrustRegionView(cast(TrustRegionState, self.trust_region), center, lo, hi,
                                              self.space.from_unit(center),
                                              self.space.from_unit(lo), self.space.from_unit(hi))
        unit = np.clip(unit, 0.0, 1.0)
        values = self.space.from_unit(unit)
        beta, noise = self.space.xts_settings(values)
        return RoundProposal(**common, beta=beta, noise_sd=noise, unit=unit, values=values, trust_region=region_view,
                             gp=gp_snap, details=details)

    # ------------------------------------------------------------------ tell
    def tell(self, outcome: RoundOutcome, proposal: RoundProposal | None = None) -> None:
        """Record the outcome of the pending round.

        ``proposal`` is the proposal the cohort actually ran, when it was stored rather than kept in
        memory (a real study resumed from its store); it must be for the pending round. By default
        the pending proposal of :meth:`ask` is used.
        """
        if proposal is None:
            proposal = self.ask()
        elif proposal.round_index != self.round_index:
            raise ValueError(f"the proposal is for round {proposal.round_index}, but round {self.round_index} is pending")
        else:
            self._pending = proposal
        returns = np.asarray(outcome.returns, dtype=float).reshape(-1)
        if returns.shape[0] != proposal.size:
            raise ValueError(f"round {proposal.round_index} has {proposal.size} participants, got {returns.shape[0]} returns")
        if not np.isfinite(returns).all():
            raise ValueError("returns must be finite numbers")
        self.data_features = np.concatenate([self.data_features, outcome.features])
        self.data_actions = np.concatenate([self.data_actions, np.asarray(outcome.actions, dtype=np.int64)])
        self.data_rewards = np.concatenate([self.data_rewards, outcome.rewards])
        if proposal.phase == PHASE_MRT:
            self.mrt_prior = fit_linear_prior(outcome.features, outcome.actions, outcome.rewards, self.broad_prior(),
                                              self.config.policy.reward_noise_sd)
        if proposal.unit is not None:
            self.X = np.concatenate([self.X, proposal.unit])
            self.Y = np.concatenate([self.Y, returns])
            self._advance_trust_region(proposal, returns)
        self.rounds.append(_RoundRecord(proposal.phase, proposal.size))
        self.round_index += 1
        self._pending = None

    def _advance_trust_region(self, proposal: RoundProposal, returns: np.ndarray) -> None:
        if not self.spec.trust_region:
            return
        sizes = self.config.schedule.round_sizes
        nxt = proposal.round_index + 1
        next_batch = sizes[nxt] if nxt < len(sizes) else proposal.size
        if proposal.phase == PHASE_SOBOL:
            self.trust_region = init_trust_region(self.space.dim, next_batch, float(self.Y.max()),
                                                  self.config.optimiser.trust_region)
        elif self.trust_region is not None:
            strategy = self.strategy  # may the region restart, with the rounds left from the next one on?
            allow = True if strategy is None else strategy.allow_restart(self.config.optimiser, len(sizes) - nxt)
            self.trust_region = update_trust_region(self.trust_region, returns, next_batch, allow_restart=allow)

    # ------------------------------------------------------------------ persistence
    def state_dict(self) -> dict:
        """JSON-ready state after the last ``tell`` (a pending proposal is recomputed identically by ``ask``)."""
        return {
            "config": self.config.to_dict(), "repetition": self.repetition, "round_index": self.round_index,
            "X": self.X.tolist(), "Y": self.Y.tolist(), "data_features": self.data_features.tolist(),
            "data_actions": self.data_actions.tolist(), "data_rewards": self.data_rewards.tolist(),
            "mrt_prior": None if self.mrt_prior is None else self.mrt_prior.to_dict(),
            "trust_region": None if self.trust_region is None else self.trust_region.to_dict(),
            "rounds": [[r.phase, r.size] for r in self.rounds],
        }

    @classmethod
    def from_state_dict(cls, state: dict) -> "Study":
        study = cls(StudyConfig.from_dict(state["config"]), state["repetition"])
        F, d = study.config.num_features, study.space.dim
        study.round_index = int(state["round_index"])
        study.X = np.asarray(state["X"], dtype=float).reshape(-1, d)
        study.Y = np.asarray(state["Y"], dtype=float).reshape(-1)
        study.data_features = np.asarray(state["data_features"], dtype=float).reshape(-1, F)
        study.data_actions = np.asarray(state["data_actions"], dtype=np.int64).reshape(-1)
        study.data_rewards = np.asarray(state["data_rewards"], dtype=float).reshape(-1)
        study.mrt_prior = None if state["mrt_prior"] is None else GaussianPrior.from_dict(state["mrt_prior"])
        study.trust_region = None if state["trust_region"] is None else TrustRegionState.from_dict(state["trust_region"])
        study.rounds = [_RoundRecord(p, int(n)) for p, n in state["rounds"]]
        return study

    # ------------------------------------------------------------------ recommendation
    @with_engine_threads
    def recommend(self) -> Recommendation:
        """The parameters a designer would deploy after the study."""
        prior = self.current_prior() if self.round_index > 0 else self.broad_prior()
        if self.spec.family == "ts" or self.X.shape[0] == 0:
            # standard TS: all biases 0, the configured reward noise
            values = np.concatenate([np.zeros(3), np.full(self.space.dim - 3, self.config.policy.reward_noise_sd)])
            return Recommendation(values, None, None, None, prior, np.zeros(NUM_ACTIONS),
                                  np.full(NUM_ACTIONS, self.config.policy.reward_noise_sd))
        torch.manual_seed(round_seed(self.config.seed, self.repetition, self.round_index, SeedStream.ASK))
        model = fit_gp(self.X, self.Y, self.config.optimiser.gp, noise_prior=self.gp_noise_prior)
        mean, sd = posterior_mean_sd(model, self.X)
        k = int(np.argmax(mean))
        values = self.space.from_unit(self.X[k])
        beta, noise = self.space.xts_settings(values[None])
        return Recommendation(values, self.X[k].copy(), float(mean[k]), float(sd[k]), prior, beta[0], noise[0], k)

    @with_engine_threads
    def recommendation_interval(self, rec: Recommendation | None = None) -> ReturnInterval | None:
        """The honest 95% interval of the mean return at the recommended parameters (None before any BO data).

        See :mod:`bots_engine.optimisation.interval`: a noise-floored GP and a bootstrap of picking the
        best point; seeded from ``(seed, repetition, round, stream 3)``, so it is reproducible.
        """
        rec = self.recommend() if rec is None else rec
        if rec.point is None:
            return None
        seed = round_seed(self.config.seed, self.repetition, self.round_index, INTERVAL_STREAM)
        return recommendation_interval(self.X, self.Y, rec.point, self.config.optimiser.gp, seed, rec.gp_mean)
