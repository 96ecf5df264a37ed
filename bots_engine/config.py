"""The one validated configuration object that describes a whole study.

``StudyConfig`` drives the simulator, the study runner, the CLI, presets and saved studies.
It is a frozen pydantic v2 model with five sections plus a seed:

* ``dynamics``  - the JITAI simulator (docs/method.md §1): every parameter, the observed features,
  the deterministic or stochastic variant and the context noise sigma.
* ``schedule``  - MRT size, Sobol size, the BO batch size of every later round (the shorthand
  ``"R14B10"`` means 14 rounds in all: MRT, Sobol and 12 BO rounds of 10), episode length,
  days between rounds and the start date.
* ``policy``    - the xTS parameter space searched by BO and its bounds, the prior settings and
  the prior mode (``fixed`` = TS(Fixed), ``update`` = TS(Update)).
* ``optimiser`` - the method and the acquisition / GP / trust-region settings.
* ``baselines`` - hyperparameters of the deep-RL baselines REINFORCE, DQN and PPO (docs/method.md §5).

Invalid input raises :class:`ConfigError` whose ``problems`` list holds one message per problem,
each naming the field, the value given and the allowed range.
"""

from __future__ import annotations

import base64
import datetime as _dt
import json
import math
import re
import tomllib
import zlib
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import tomli_w
from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model, field_validator, model_validator

from .features import FEATURE_NAMES
from .methods import SETTINGS_SECTIONS, BudgetAwareConfig, MethodSettings, get_method  # noqa: F401 (re-exported)

# BudgetAwareConfig (re-exported here): the budget-aware methods' settings, beside their MethodSpec in bots_engine.methods

# FEATURE_NAMES (re-exported here): the observable features, one row each in bots_engine.features.FEATURES

SPACES: tuple[str, ...] = ("beta", "beta+sigma", "beta+sigma_a")
NUM_ACTIONS = 4
ACTION_NAMES: tuple[str, ...] = ("none", "generic", "tailored_0", "tailored_1")
"""Actions: 0 no message, 1 generic message, 2 message tailored to context 0, 3 tailored to context 1."""

MAX_CONFIG_BYTES = 1_000_000  # a study config is a few kB; anything this large is not one
MAX_STEPS = 100_000.0  # a day's step count, and any gain or noise of it, is at most this
MAX_ROUND = 100_000  # participants in one round
MAX_PARTICIPANTS = 1_000_000  # participants of a whole study
MAX_DURATION_DAYS = 36_500  # a hundred years of study calendar
MAX_BO_BATCH = 1_000  # points one BO round proposes jointly (the acquisition optimises all of them at once)
MAX_GP_POINTS = 2_000  # evaluated points a study's GP is fitted to (exact GP: the work grows with their cube)
MAX_MEMORY_BYTES = 4 * 2**30  # what the largest cohort (and a replay buffer) may need in memory
MAX_ONE_HOT_DAYS = 100  # episode length up to which a one-hot day vector may be observed
_SCHEDULE_RE = re.compile(r"^\s*R\s*(\d+)\s*B\s*(\d+)\s*$", re.IGNORECASE)


class ConfigError(ValueError):
    """Raised for invalid configuration; ``problems`` holds one readable message per problem."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        super().__init__("invalid configuration:\n  - " + "\n  - ".join(self.problems))

    def __reduce__(self):  # pickled across worker processes with its problems, not its rendered message
        return (type(self), (self.problems,))


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, validate_default=True)


class DynamicsConfig(_Section):
    """JITAI simulator parameters (docs/method.md §1). Symbols in brackets are the paper's."""

    habituation_decay: float = Field(0.1, ge=0.0, le=1.0, description="[delta_h] decay of h on a day without message")
    habituation_increment: float = Field(0.05, ge=0.0, le=1.0, description="[eps_h] increase of h per message")
    disengagement_decay: float = Field(0.1, ge=0.0, le=1.0, description="[delta_d] decay of d after a correct message")
    disengagement_increment: float = Field(0.4, ge=0.0, le=1.0, description="[eps_d] increase of d after a wrong message")
    baseline_steps: tuple[float, float] = Field((0.1, 0.1), description="[mu_s] reward without message, per context")
    generic_reward: float = Field(50.0, ge=0.0, le=MAX_STEPS, description="[rho_1] gain of a generic message")
    tailored_reward: float = Field(200.0, ge=0.0, le=MAX_STEPS, description="[rho_2] gain of the correctly tailored message")
    wrong_tailored_reward: float = Field(0.0, ge=0.0, le=MAX_STEPS, description="[rho_3] gain of the wrongly tailored message")
    disengagement_threshold: float = Field(0.99, gt=0.0, le=1.0, description="[D_threshold] d' at which the participant leaves")
    context_noise: float = Field(0.1, ge=0.0, le=10.0, description="[sigma] sd of the context feature x ~ N(c, sigma^2)")
    observed_features: tuple[str, ...] = Field(("C", "H", "D"), description="features the policy sees, in order")
    day_one_hot: bool = Field(False, description="append a one-hot day-of-study vector to the observation")
    variant: Literal["deterministic", "stochastic"] = "deterministic"
    stochastic_kind: Literal["uniform", "beta"] = Field("uniform", description="noise on h' and d' in the stochastic variant")
    stochastic_width: float = Field(0.1, ge=0.0, le=1.0, description="relative half-width a of the uniform noise")
    stochastic_concentration: float = Field(100.0, ge=1e-3, le=1e6, description="Beta concentration kappa")
    step_noise_sd: float = Field(5.0, ge=0.0, le=MAX_STEPS, description="[sigma_s] sd of the Gamma noise on the step count s'")
    real_unit: str = Field("", max_length=40, description="optional: the real unit a model unit of return stands for, "
                                                          "e.g. steps (empty: returns stay in model units)")
    real_per_model_unit: float = Field(1.0, gt=0.0, le=1e6, description="how many real units one model unit of return "
                                                                        "is (with real_unit; results are not changed)")

    @field_validator("real_unit")
    @classmethod
    def _plain_unit(cls, v: str) -> str:
        v = v.strip()
        if any(not (ch.isalnum() or ch in " -_/.%()") for ch in v):
            raise ValueError(f"a unit is letters, digits, spaces and - _ / . % ( ) only, got {v[:40]!r}")
        return v

    @field_validator("baseline_steps")
    @classmethod
    def _non_negative_steps(cls, v: tuple[float, float]) -> tuple[float, float]:
        for x in v:
            if not math.isfinite(x) or not 0 <= x <= MAX_STEPS:
                raise ValueError(f"each value must be a number in 0..{MAX_STEPS:g}, got {x!r}")
        return v

    @field_validator("observed_features")
    @classmethod
    def _known_features(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        unknown = [f for f in v if f not in FEATURE_NAMES]
        if unknown:
            raise ValueError(f"unknown feature name(s) {unknown}; allowed: {', '.join(FEATURE_NAMES)}")
        if len(set(v)) != len(v):
            raise ValueError(f"features must not repeat, got {list(v)}")
        return v


class ScheduleConfig(_Section):
    """Round schedule: round 0 is the MRT, round 1 the Sobol batch, then one BO round per batch size."""

    mrt_size: int = Field(10, ge=1, le=MAX_ROUND, description="participants of the micro-randomised trial (round 0)")
    sobol_size: int = Field(10, ge=1, le=MAX_ROUND, description="participants of the Sobol round (round 1)")
    batch_sizes: tuple[int, ...] = Field((10,) * 12, description="participants per BO round; accepts 'R14B10'")
    budget: int | None = Field(None, ge=1, le=MAX_PARTICIPANTS,
                               description="if given, must equal mrt + sobol + sum(batch_sizes)")
    episode_length: int = Field(50, ge=1, le=365, description="days per participant [L] (at most a year)")
    days_between_rounds: int = Field(0, ge=0, le=3650, description="gap in days between the end of a round and the next")
    start_date: _dt.date = Field(_dt.date(2027, 1, 4), ge=_dt.date(1990, 1, 1), le=_dt.date(2100, 12, 31),
                                 description="first day of round 0")

    @field_validator("batch_sizes", mode="before")
    @classmethod
    def _parse_shorthand(cls, v: Any) -> Any:
        if isinstance(v, str):
            return parse_schedule(v)
        return v

    @field_validator("batch_sizes")
    @classmethod
    def _positive_batches(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        if not v:
            raise ValueError("at least one BO round is needed (round 2 on); e.g. 'R3B10' is one BO round of 10")
        bad = [b for b in v if not 1 <= b <= MAX_ROUND]
        if bad:
            raise ValueError(f"every batch size must be in 1..{MAX_ROUND}, got {bad[:5]}")
        if len(v) > 10_000:
            raise ValueError(f"at most 10000 BO rounds, got {len(v)}")
        return v

    @model_validator(mode="after")
    def _budget_matches(self) -> "ScheduleConfig":
        if self.total_participants > MAX_PARTICIPANTS:
            raise ValueError(f"the schedule has {self.total_participants:,} participants; at most {MAX_PARTICIPANTS:,}")
        if self.duration_days > MAX_DURATION_DAYS:
            raise ValueError(f"the study would last {self.duration_days:,} days; at most {MAX_DURATION_DAYS:,} "
                             "(fewer rounds, shorter episodes or shorter gaps)")
        if self.budget is not None and self.total_participants != self.budget:
            raise ValueError(
                f"budget = {self.budget} disagrees with the schedule's participant total "
                f"{self.total_participants} (mrt {self.mrt_size} + sobol {self.sobol_size} + "
                f"BO {sum(self.batch_sizes)})"
            )
        return self

    @property
    def total_participants(self) -> int:
        return self.mrt_size + self.sobol_size + sum(self.batch_sizes)

    @property
    def num_rounds(self) -> int:
        return 2 + len(self.batch_sizes)

    @property
    def round_sizes(self) -> tuple[int, ...]:
        return (self.mrt_size, self.sobol_size, *self.batch_sizes)

    def round_dates(self, round_index: int) -> tuple[_dt.date, _dt.date]:
        """First and last day of round ``round_index``'s cohort (rounds follow each other, with the gap between)."""
        start = self.start_date + _dt.timedelta(days=round_index * (self.episode_length + self.days_between_rounds))
        return start, start + _dt.timedelta(days=self.episode_length - 1)

    @property
    def duration_days(self) -> int:
        """Calendar days from the first day of round 0 to the last day of the last round."""
        return self.num_rounds * self.episode_length + (self.num_rounds - 1) * self.days_between_rounds

    @property
    def label(self) -> str:
        """``R14B10`` when all BO batches are equal, else an explicit list."""
        if self.batch_sizes and len(set(self.batch_sizes)) == 1:
            return f"R{self.num_rounds}B{self.batch_sizes[0]}"
        return "R" + str(self.num_rounds) + "[" + ",".join(map(str, self.batch_sizes)) + "]"


def parse_schedule(text: str) -> tuple[int, ...]:
    """``"R14B10"`` -> twelve BO rounds of 10 (R counts every round, MRT and Sobol included)."""
    m = _SCHEDULE_RE.match(text)
    if not m:
        raise ValueError(f"schedule shorthand must look like 'R14B10' (R >= 3 rounds in all, B >= 1), got {text!r}")
    rounds, batch = int(m.group(1)), int(m.group(2))
    if rounds < 3 or batch < 1:
        raise ValueError(f"schedule shorthand needs R >= 3 and B >= 1, got {text!r}")
    return (batch,) * (rounds - 2)


def episodes_schedule(episodes: int, batch: int = 1, mrt_size: int = 10) -> dict[str, Any]:
    """Schedule overrides for an unlimited-budget run of ``episodes`` episodes in all.

    Round 0 keeps its ``mrt_size`` participants (the MRT whose data give TS and BOTS their prior;
    for the deep-RL baselines an ordinary first round); every later round has ``batch``
    participants (the last may be smaller). ``batch = 1`` is the sequential mode of the paper's "no
    episode limit" experiment.
    """
    problems = []
    if batch < 1:
        problems.append(f"--batch: must be >= 1, got {batch}")
    elif episodes < mrt_size + batch + 1:
        problems.append(f"--episodes: must be at least MRT {mrt_size} + 2 rounds of {batch} = "
                        f"{mrt_size + batch + 1} or more, got {episodes}")
    elif episodes > 1_000_000:
        problems.append(f"--episodes: at most 1000000, got {episodes}")
    if problems:
        raise ConfigError(problems)
    rest = episodes - mrt_size - batch
    sizes = [batch] * (rest // batch) + ([rest % batch] if rest % batch else [])
    return {"mrt_size": mrt_size, "sobol_size": batch, "batch_sizes": sizes, "budget": None}


class PolicyConfig(_Section):
    """xTS settings: the searched parameter space and the prior (docs/method.md §2-4)."""

    space: Literal["beta", "beta+sigma", "beta+sigma_a"] = "beta"
    beta_bounds: tuple[float, float] = Field((-100.0, 0.0), description="bounds of each action bias beta_1..beta_3")
    sigma_bounds: tuple[float, float] = Field((0.1, 50.0), description="bounds of each reward-noise sd sigma_Y")
    prior_mean: float = Field(0.0, ge=-1e6, le=1e6, description="broad prior mean of every weight")
    prior_variance: float = Field(100.0, ge=1e-6, le=1e8, description="broad prior covariance is prior_variance * I")
    reward_noise_sd: float = Field(25.0, ge=1e-3, le=1e6,
                                   description="sigma_Y used when sigma is not searched and for prior fits")
    prior_mode: Literal["fixed", "update"] = Field("fixed", description="TS(Fixed) or TS(Update) priors across rounds")
    mrt_action_probabilities: tuple[float, float, float, float] | None = Field(
        None, description="randomisation of the MRT round; None = uniform over the 4 actions"
    )
    probability_nodes: int = Field(64, ge=8, le=512, description="Gauss-Hermite nodes for the chosen-action probability")

    @field_validator("beta_bounds", "sigma_bounds")
    @classmethod
    def _ordered(cls, v: tuple[float, float], info: Any) -> tuple[float, float]:
        lo, hi = v
        if not lo < hi:
            raise ValueError(f"lower bound must be below upper bound, got [{lo}, {hi}]")
        if info.field_name == "sigma_bounds" and not 1e-3 <= lo < hi <= 1e6:
            raise ValueError(f"sigma bounds must lie in 0.001..1e6, got [{lo}, {hi}]")
        if info.field_name == "beta_bounds" and not -1e6 <= lo < hi <= 1e6:
            raise ValueError(f"beta bounds must lie in -1e6..1e6, got [{lo}, {hi}]")
        return v

    @field_validator("mrt_action_probabilities")
    @classmethod
    def _distribution(cls, v: tuple[float, ...] | None) -> tuple[float, ...] | None:
        if v is None:
            return v
        if any(p < 0 for p in v) or abs(sum(v) - 1.0) > 1e-6:
            raise ValueError(f"must be 4 probabilities >= 0 summing to 1, got {list(v)}")
        return v


class TrustRegionConfig(_Section):
    """TuRBO state constants (Eriksson et al. 2019; docs/method.md §4)."""

    length_init: float = Field(0.8, gt=0.0, le=2.0)
    length_min: float = Field(0.5**7, gt=0.0, le=1.0)
    length_max: float = Field(1.6, gt=0.0, le=4.0)
    success_tolerance: int = Field(3, ge=1, le=1000, description="successes in a row that double the side")
    improvement_threshold: float = Field(1e-3, ge=0.0, le=1.0, description="relative gain over best that counts as success")
    center: Literal["best_observed", "best_posterior_mean"] = Field(
        "best_observed", description="centre on the best observed return (paper) or the best GP mean among evaluated points")

    @model_validator(mode="after")
    def _ordered(self) -> "TrustRegionConfig":
        if not self.length_min < self.length_init <= self.length_max:
            raise ValueError(
                f"need length_min < length_init <= length_max, got {self.length_min}, {self.length_init}, {self.length_max}"
            )
        return self


class GPConfig(_Section):
    """GP hyper-priors of the paper (docs/method.md §4)."""

    lengthscale_prior: tuple[float, float] = Field((3.0, 6.0), description="Gamma(concentration, rate) on lengthscales")
    outputscale_prior: tuple[float, float] = Field((2.0, 0.15), description="Gamma(concentration, rate) on output scale")
    noise_init_sd: float = Field(0.7, gt=0.0, le=10.0, description="initial likelihood noise sd (standardised units)")

    @field_validator("lengthscale_prior", "outputscale_prior")
    @classmethod
    def _positive(cls, v: tuple[float, float]) -> tuple[float, float]:
        if any(not 0 < x <= 1e6 for x in v):
            raise ValueError(f"Gamma parameters must be in (0, 1e6], got {list(v)}")
        return v


class _OptimiserFields(_Section):
    """How later rounds' parameters are chosen."""

    method: str = Field("turbo-qei", description="the study method: a name of bots_engine.methods.METHODS")
    mc_samples: int = Field(128, ge=16, le=4096, description="quasi-MC samples of q-acquisition functions")
    num_restarts: int = Field(4, ge=1, le=100, description="L-BFGS restarts of the acquisition optimiser")
    raw_samples: int = Field(128, ge=8, le=10_000, description="raw samples to seed the restarts")
    max_iterations: int = Field(60, ge=1, le=10_000, description="L-BFGS iterations per acquisition optimisation")
    best_f: Literal["observed", "posterior_mean"] = Field(
        "observed", description="qEI incumbent: best observed return (paper) or best GP mean at evaluated points")
    ts_candidates: int = Field(2000, ge=10, le=100_000, description="candidate points of turbo-ts and turbo-pts")
    first_bo_round_global: bool = Field(False, description="the first BO round after Sobol optimises over the whole cube")
    recommendation_participants: int = Field(100, ge=1, le=100_000,
                                             description="fresh participants to score the final recommendation")
    trust_region: TrustRegionConfig = TrustRegionConfig()
    gp: GPConfig = GPConfig()

    @field_validator("method")
    @classmethod
    def _known_method(cls, v: str) -> str:
        get_method(v)  # ValueError naming the allowed methods
        return v

    def method_settings(self, key: str) -> MethodSettings:
        """The settings section ``key`` (a method's ``settings_key``, e.g. ``budget_aware``)."""
        section = getattr(self, key, None)
        if not isinstance(section, MethodSettings):
            raise KeyError(f"no method settings section {key!r}; the config has: {', '.join(SETTINGS_SECTIONS)}")
        return section


if TYPE_CHECKING:
    OptimiserConfig = _OptimiserFields
else:  # the fields above plus one section per method with settings of its own (bots_engine.methods.SETTINGS_SECTIONS)
    OptimiserConfig = create_model(
        "OptimiserConfig", __base__=_OptimiserFields, __module__=__name__, __doc__=_OptimiserFields.__doc__,
        **{key: (model, model()) for key, model in SETTINGS_SECTIONS.items()})


# ----- deep-RL baselines (docs/method.md §5): every hyperparameter of every baseline lives here ---------------
class ReinforceConfig(_Section):
    """REINFORCE (Williams 1992): softmax policy, one hidden layer; one update per round."""

    hidden_size: int = Field(128, ge=1, le=4096, description="units of the single hidden layer")
    learning_rate: float = Field(6e-4, gt=0.0, le=1.0, description="Adam learning rate")
    gamma: float = Field(0.99, ge=0.0, le=1.0, description="discount of the return-to-go")
    reward_scale: float = Field(0.01, gt=0.0, le=1.0, description="rewards are multiplied by this before learning")


class DQNConfig(_Section):
    """DQN (Mnih et al. 2015): epsilon-greedy, replay buffer, target network; one update per study day."""

    hidden_sizes: tuple[Annotated[int, Field(ge=1, le=4096)], ...] = Field(
        (128, 128), min_length=1, max_length=8, description="units of each hidden layer (1..4096, at most 8 layers)")
    batch_size: int = Field(64, ge=1, le=65_536, description="replay minibatch per episode running in the round")
    learning_rate: float = Field(5e-4, gt=0.0, le=1.0, description="Adam learning rate")
    gamma: float = Field(0.99, ge=0.0, le=1.0, description="discount")
    epsilon_start: float = Field(1.0, ge=0.0, le=1.0)
    epsilon_end: float = Field(0.01, ge=0.0, le=1.0)
    epsilon_decrement: float = Field(0.001, ge=0.0, le=1.0, description="linear decrease of epsilon per study day")
    target_update_steps: int = Field(1000, ge=1, le=10_000_000, description="study days between target-network replacements")
    buffer_size: int = Field(100_000, ge=1, le=10_000_000, description="replay capacity in transitions")
    reward_scale: float = Field(0.01, gt=0.0, le=1.0, description="rewards are multiplied by this before learning")


class PPOConfig(_Section):
    """PPO (Schulman et al. 2017) with a clipped objective and GAE; one update every ``horizon`` days."""

    actor_hidden_sizes: tuple[Annotated[int, Field(ge=1, le=4096)], ...] = Field(
        (256, 256), min_length=1, max_length=8, description="policy network hidden layers (1..4096 units, at most 8)")
    critic_hidden_sizes: tuple[Annotated[int, Field(ge=1, le=4096)], ...] = Field(
        (256, 256, 256), min_length=1, max_length=8, description="value network hidden layers (1..4096 units, at most 8)")
    minibatch_size: int = Field(64, ge=1, le=65_536)
    learning_rate: float = Field(1e-3, gt=0.0, le=1.0, description="Adam learning rate (actor and critic)")
    horizon: int = Field(20, ge=1, le=3650, description="days of rollout between updates")
    epochs: int = Field(4, ge=1, le=100, description="passes over each rollout")
    clip: float = Field(0.1, gt=0.0, le=1.0, description="policy-ratio clip")
    gamma: float = Field(0.99, ge=0.0, le=1.0)
    gae_lambda: float = Field(0.95, ge=0.0, le=1.0)
    value_coef: float = Field(0.5, ge=0.0, le=100.0, description="weight of the critic loss")
    reward_scale: float = Field(0.01, gt=0.0, le=1.0, description="rewards are multiplied by this before learning")


class BaselinesConfig(_Section):
    """Hyperparameters of the deep-RL baselines (the paper's, docs/method.md §5)."""

    reinforce: ReinforceConfig = ReinforceConfig()
    dqn: DQNConfig = DQNConfig()
    ppo: PPOConfig = PPOConfig()


class StudyConfig(_Section):
    """A whole study. ``StudyConfig()`` is the paper's default scenario (TuRBO(qEI), beta, R14 B10)."""

    name: str = Field("default", min_length=1, max_length=200)
    seed: int = Field(0, ge=0, le=2**63 - 1)
    repetitions: int = Field(1, ge=1, le=10_000)
    dynamics: DynamicsConfig = DynamicsConfig()
    schedule: ScheduleConfig = ScheduleConfig()
    policy: PolicyConfig = PolicyConfig()
    optimiser: OptimiserConfig = OptimiserConfig()
    baselines: BaselinesConfig = BaselinesConfig()

    @model_validator(mode="after")
    def _fits_in_a_run(self) -> "StudyConfig":
        """Checks across sections, so that a config that validates also runs (in memory and in reasonable time)."""
        problems = []
        s, d = self.schedule, self.dynamics
        if d.day_one_hot and s.episode_length > MAX_ONE_HOT_DAYS:
            problems.append(f"dynamics.day_one_hot: a one-hot day vector is limited to episodes of at most "
                            f"{MAX_ONE_HOT_DAYS} days (schedule.episode_length is {s.episode_length}): every day adds "
                            "a feature, and the sampler's work grows with the square of the features")
        largest = max(s.round_sizes)
        cohort = cohort_memory_bytes(largest, self.num_features, s.episode_length)
        if cohort > MAX_MEMORY_BYTES:
            problems.append(f"schedule: a round of {largest:,} participants with {self.num_features} features over "
                            f"{s.episode_length} days needs about {cohort / 2**30:,.1f} GiB; at most "
                            f"{MAX_MEMORY_BYTES / 2**30:g} GiB (smaller rounds or fewer features)")
        spec = get_method(self.optimiser.method)
        points = s.sobol_size + sum(s.batch_sizes)
        if spec.searches_space and points > MAX_GP_POINTS:
            problems.append(f"schedule: {self.optimiser.method} fits a GP to every participant after the MRT "
                            f"({points:,} here: the Sobol round and the BO rounds); at most {MAX_GP_POINTS:,} - the "
                            "exact GP's work grows with the cube of its points (fewer or smaller rounds)")
        if spec.fits_gp and max(s.batch_sizes) > MAX_BO_BATCH:
            problems.append(f"schedule.batch_sizes: a BO round proposes its points jointly; at most {MAX_BO_BATCH} per "
                            f"round for {self.optimiser.method}, got {max(s.batch_sizes):,}")
        buffer = self.baselines.dqn.buffer_size * (2 * self.num_features + 3) * 8
        if self.optimiser.method == "dqn" and buffer > MAX_MEMORY_BYTES:
            problems.append(f"baselines.dqn.buffer_size: {self.baselines.dqn.buffer_size:,} transitions need about "
                            f"{buffer / 2**30:,.1f} GiB; at most {MAX_MEMORY_BYTES / 2**30:g} GiB")
        if problems:
            raise ValueError("\n".join(problems))  # one problem a line, each naming its own field
        return self

    # ----- construction helpers -------------------------------------------------------------
    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "StudyConfig":
        if not isinstance(data, dict):
            raise ConfigError([f"config: must be a table of sections, got {type(data).__name__}"])
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            raise ConfigError(format_validation_error(exc)) from None
        except RecursionError:
            raise ConfigError(["config: nested too deeply to be a study config"]) from None

    @classmethod
    def from_toml(cls, path: str | Path) -> "StudyConfig":
        """The config in a TOML file; ``ConfigError`` naming the file for anything that is not a valid config."""
        path = Path(path)
        if path.is_dir():
            raise ConfigError([f"{path}: is a folder, not a config file"])
        try:
            size = path.stat().st_size
        except FileNotFoundError:
            raise ConfigError([f"config file {str(path)!r} does not exist"]) from None
        except OSError as exc:
            raise ConfigError([f"{path}: cannot be read ({exc.strerror or exc})"]) from None
        if size > MAX_CONFIG_BYTES:
            raise ConfigError([f"{path}: {size:,} bytes; a study config is at most {MAX_CONFIG_BYTES:,} bytes"])
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise ConfigError([f"{path}: cannot be read ({exc.strerror or exc})"]) from None
        return cls.from_toml_text(data, str(path))

    @classmethod
    def from_toml_text(cls, text: str | bytes, source: str = "config") -> "StudyConfig":
        """The config in TOML text (an upload, say); ``source`` names it in the messages."""
        if isinstance(text, bytes):
            if len(text) > MAX_CONFIG_BYTES:
                raise ConfigError([f"{source}: {len(text):,} bytes; a study config is at most {MAX_CONFIG_BYTES:,} bytes"])
            try:
                text = text.decode("utf-8")
            except UnicodeDecodeError as exc:
                raise ConfigError([f"{source}: not UTF-8 text (byte {exc.start}); a study config is a TOML text "
                                   "file"]) from None
        if len(text) > MAX_CONFIG_BYTES:
            raise ConfigError([f"{source}: {len(text):,} characters; a study config is at most {MAX_CONFIG_BYTES:,}"])
        if not text.strip():
            raise ConfigError([f"{source}: the file is empty (a config needs at least one setting; the built-in "
                               "default study is used when no config is given)"])
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError([f"{source}: not valid TOML ({exc})"]) from None
        except RecursionError:
            raise ConfigError([f"{source}: nested too deeply to be a study config"]) from None
        if not data:
            raise ConfigError([f"{source}: the file sets nothing (only comments); a config needs at least one setting "
                               "(the built-in default study is used when no config is given)"])
        return cls.from_dict(data)

    def to_url_token(self) -> str:
        """The config as a short URL-safe token: the settings that differ from the default, compressed.

        ``StudyConfig.from_url_token(cfg.to_url_token()) == cfg``; the dashboard keeps the current
        design in its address this way, so a reload or a shared link reopens it.
        """
        diff = _diff(self.to_dict(), StudyConfig().to_dict())
        raw = json.dumps(diff, separators=(",", ":"), sort_keys=True).encode("utf-8")
        return base64.urlsafe_b64encode(zlib.compress(raw, 9)).decode("ascii").rstrip("=")

    @classmethod
    def from_url_token(cls, token: str) -> "StudyConfig":
        try:
            raw = zlib.decompress(base64.urlsafe_b64decode(token + "=" * (-len(token) % 4)), bufsize=MAX_CONFIG_BYTES)
            diff = json.loads(raw.decode("utf-8"))
        except (ValueError, zlib.error, UnicodeDecodeError, RecursionError):
            raise ConfigError(["the link's design: not a design this version can read (the link may be cut off)"]) \
                from None
        if not isinstance(diff, dict):
            raise ConfigError(["the link's design: not a design this version can read"])
        return StudyConfig().with_overrides(**diff)

    @classmethod
    def from_json(cls, text: str) -> "StudyConfig":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ConfigError([f"not valid JSON ({exc})"]) from None
        return cls.from_dict(data)

    def to_dict(self) -> dict[str, Any]:
        return self.model_dump(mode="json", exclude_none=True)

    def to_toml(self) -> str:
        return tomli_w.dumps(self.to_dict())

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    def save_toml(self, path: str | Path) -> None:
        Path(path).write_text(self.to_toml(), encoding="utf-8")

    def with_overrides(self, **sections: Any) -> "StudyConfig":
        """Deep-merge overrides, e.g. ``cfg.with_overrides(optimiser={"method": "bo-qei"})``; revalidated."""
        return StudyConfig.from_dict(_merge(self.to_dict(), sections))

    # ----- derived quantities -----------------------------------------------------------------
    @property
    def num_features(self) -> int:
        """Length of the xTS feature vector [1, obs...]."""
        return 1 + len(feature_names(self))


def feature_names(config: StudyConfig) -> list[str]:
    """The observation's columns in order: the observed features, then ``day_0 .. day_{L-1}`` with the day vector.

    The one list of feature columns: decision logs, ``prior.json``, ``decisions.csv`` and the
    store's exports all name their columns from it.
    """
    names = list(config.dynamics.observed_features)
    if config.dynamics.day_one_hot:
        names += [f"day_{t}" for t in range(config.schedule.episode_length)]
    return names


def effective_prior_mode(config: StudyConfig) -> str:
    """``fixed`` or ``update``: the prior mode a study of ``config`` runs in.

    The method's own where it fixes one (the TS baselines: ``ts-fixed``, ``ts-update``), else the
    configured ``policy.prior_mode``. Summaries, the study and the dashboard all name it from here.
    """
    return get_method(config.optimiser.method).prior_mode or config.policy.prior_mode


COSMETIC: dict[str, tuple[str, ...]] = {"": ("name", "repetitions"),
                                        "schedule": ("start_date", "days_between_rounds", "budget"),
                                        "dynamics": ("real_unit", "real_per_model_unit")}
"""Fields that never change a simulated result, by section (``""``: the top level): the name, the repetitions
field, the calendar (start date, days between rounds), the budget check and the real unit returns are shown in."""


def simulation_settings(config: StudyConfig) -> dict:
    """The config as a dict without the fields that do not change a simulated result (:data:`COSMETIC`).

    What changes a result, and so what keys it: the result cache (``simulation.cache``), the sweeps'
    task keys (``sweeps.spec``). A method's own settings section is dropped for every other method
    (only those methods read it).
    """
    data = config.to_dict()
    for section, names in COSMETIC.items():
        target = data if not section else data.get(section, {})
        for name in names:
            target.pop(name, None)
    own = get_method(config.optimiser.method).settings_key
    for key in SETTINGS_SECTIONS:  # a method's settings section changes only its own results
        if key != own:
            data.get("optimiser", {}).pop(key, None)
    return data


def format_validation_error(exc: ValidationError) -> list[str]:
    """One line per problem: ``field.path: message (got value)``."""
    problems = []
    errors = exc.errors()
    locs = [tuple(map(str, e["loc"])) for e in errors]
    for err, loc_parts in zip(errors, locs):
        loc = ".".join(loc_parts) or "config"
        msg = err["msg"]
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, "):]
        if "after validation" in msg and any(o[:len(loc_parts)] == loc_parts and len(o) > len(loc_parts) for o in locs):
            continue  # "a tuple needs an item" after its only item was refused: the item's own message says it
        if err["type"] == "extra_forbidden":
            msg = "unknown field (check the spelling; see `bots validate` output for the allowed fields)"
        if not loc_parts and err["type"] == "value_error":  # a check across sections: each line names its field
            problems += msg.split("\n")
            continue
        given = err.get("input")
        given_txt = "" if isinstance(given, dict) or "got " in msg else f" (got {given!r})"
        problems.append(f"{loc}: {msg}{given_txt}")
    return problems


def load_config(path: str | Path | None) -> StudyConfig:
    """The config at ``path``, or the built-in default when ``path`` is None."""
    return StudyConfig() if path is None else StudyConfig.from_toml(path)


def _diff(data: dict, base: dict) -> dict:
    """The entries of ``data`` that differ from ``base`` (nested tables compared entry by entry)."""
    out = {}
    for key, value in data.items():
        ref = base.get(key)
        if isinstance(value, dict) and isinstance(ref, dict):
            sub = _diff(value, ref)
            if sub:
                out[key] = sub
        elif value != ref:
            out[key] = value
    return out


def _merge(data: dict, overrides: dict) -> dict:
    """``data`` with ``overrides`` merged in, nested tables entry by entry (neither argument is changed)."""
    out = dict(data)
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def cohort_memory_bytes(participants: int, features: int, days: int) -> int:
    """About what simulating one cohort holds in memory: every participant's per-arm posterior and trajectory."""
    return int(participants * (4 * features * features * 8 * 2 + days * (features + 10) * 8))
