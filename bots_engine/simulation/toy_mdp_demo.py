"""The toy-MDP demonstration (docs/method.md §7): where TS, BOTS and Q-learning can and cannot reach the optimum.

Three methods on one of the deterministic two-action MDPs, episode after episode:

* ``ts``         - standard Thompson sampling (all biases 0), starting from the uninformed prior
  ``N(0, prior_variance I)`` and carrying its posterior from one episode to the next;
* ``bots``       - xTS whose action bias ``beta_1`` (``beta_0 = 0``) is chosen by TuRBO(qEI): a
  Sobol first round of 2 episodes, then one episode per round; every episode starts from the same
  uninformed prior and learns within the episode;
* ``q_learning`` - tabular Q-learning (:mod:`bots_engine.baselines.q_learning`).

Each method is scored, after every episode, by the return of the policy it has learned so far -
the question the demonstration asks is which optimum each method can *find*: TS by its next
episode (its policy is its carried posterior, so this is its own episode return), BOTS by one
fresh episode of its recommended bias (the evaluated bias with the highest GP posterior mean),
Q-learning by its greedy policy. The returns of the episodes actually run (exploration included:
TuRBO's restarts, epsilon's floor) are kept as ``*_as_run`` and reported beside the scores.

The linear TS features are ``[1, one-hot state without its first entry]`` and the reward-noise sd
is ``noise_sd`` (1: the rewards are deterministic, of order 10). The bias bounds default to the
engine's ``[-100, 0]``: a bias of -100 silences the untried action whatever the uninformed prior
samples, and one near 0 leaves TS as it is. While every episode so far has returned the same (a
plateau), BOTS continues the Sobol sequence instead of optimising a flat acquisition. The score
is the mean over the last 20% of episodes; mean and standard error over repetitions.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import cast

import numpy as np
import torch

from ..baselines.q_learning import QLearner, QLearningConfig
from ..common import SeedStream
from ..config import ConfigError, GPConfig, OptimiserConfig, TrustRegionConfig
from ..environment.toy_mdps import ToyMDP, ToyMDPCohort, toy_mdp
from ..methods import get_method
from ..numerics import with_engine_threads
from ..optimisation.acquisition import no_signal, propose_batch, sobol_points
from ..optimisation.gp import fit_gp, posterior_mean_sd, snapshot
from ..optimisation.turbo import init_trust_region, trust_region_bounds, update_trust_region
from ..policy.thompson import GaussianPrior, ThompsonCohort
from ..study.core import round_seed
from ..study.summary import MeanSE
from .parallel import map_in_processes

METHOD_NAMES = ("ts", "bots", "q_learning")
STREAM_TS, STREAM_BOTS, STREAM_Q, STREAM_BOTS_EVAL = (SeedStream.TOY_TS, SeedStream.TOY_BOTS, SeedStream.TOY_Q,
                                                     SeedStream.TOY_BOTS_EVAL)  # 11, 12, 13, 14


@dataclass(frozen=True)
class ToyDemoSettings:
    """Everything the demonstration depends on."""

    episodes: int = 100
    repetitions: int = 5
    seed: int = 0
    noise_sd: float = 1.0
    prior_variance: float = 100.0
    beta_bounds: tuple[float, float] = (-100.0, 0.0)
    sobol_size: int = 2
    optimiser: OptimiserConfig = field(default_factory=OptimiserConfig)
    q_learning: QLearningConfig = field(default_factory=QLearningConfig)

    def __post_init__(self):
        problems = []
        if not 5 <= self.episodes <= 100_000:
            problems.append(f"episodes: must be in 5..100000, got {self.episodes}")
        if not 1 <= self.repetitions <= 1000:
            problems.append(f"reps: must be in 1..1000, got {self.repetitions}")
        if self.seed < 0:
            problems.append(f"seed: must be >= 0, got {self.seed}")
        rate = self.q_learning.epsilon_decay_rate
        if not 0 < rate <= 10:
            problems.append(f"q_epsilon_decay: must be in (0, 10], got {rate}")
        if problems:
            raise ConfigError(problems)


def _features(obs: np.ndarray) -> np.ndarray:
    return np.concatenate([np.ones((obs.shape[0], 1)), obs], axis=1)


def run_xts_episodes(mdp: ToyMDP, prior: GaussianPrior, beta1: np.ndarray, noise_sd: float,
                     rng: np.random.Generator) -> tuple[np.ndarray, ThompsonCohort]:
    """One episode per entry of ``beta1`` in parallel; returns ``(returns, sampler)``."""
    n = len(beta1)
    env = ToyMDPCohort(mdp, n, rng)
    beta = np.zeros((n, mdp.num_actions))
    beta[:, 1] = beta1
    sampler = ThompsonCohort(prior, beta, np.full((n, mdp.num_actions), noise_sd))
    total = np.zeros(n)
    everyone = np.ones(n, dtype=bool)
    for _ in range(env.episode_length):
        x = _features(env.observe())
        actions, _ = sampler.act(x, rng)
        reward = env.step(actions)
        sampler.update(x, actions, reward, everyone)
        total += reward
    return total, sampler


def broad_prior(mdp: ToyMDP, settings: ToyDemoSettings) -> GaussianPrior:
    return GaussianPrior.broad(mdp.num_actions, mdp.num_states, 0.0, settings.prior_variance)


def run_ts(mdp: ToyMDP, settings: ToyDemoSettings, rng: np.random.Generator) -> np.ndarray:
    """Standard TS, posterior carried across episodes; returns per episode."""
    prior = broad_prior(mdp, settings)
    out = np.zeros(settings.episodes)
    for k in range(settings.episodes):
        ret, sampler = run_xts_episodes(mdp, prior, np.zeros(1), settings.noise_sd, rng)
        out[k] = ret[0]
        prior = GaussianPrior(sampler.mean[0].copy(), sampler.cov[0].copy())
    return out


def run_bots(mdp: ToyMDP, settings: ToyDemoSettings, seed: int, rng: np.random.Generator,
             eval_rng: np.random.Generator, on_episode=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """BOTS over ``beta_1``, one episode per round after a Sobol round of ``sobol_size``.

    Returns per episode: the episode's own return, the return of the recommendation after it (the
    evaluated bias with the highest GP posterior mean, run for one fresh episode on ``eval_rng``),
    and the bias the episode used. ``on_episode(k)`` is called after episode ``k`` (progress; it may
    raise to stop the run).
    """
    lo, hi = settings.beta_bounds
    prior = broad_prior(mdp, settings)
    to_beta = lambda unit: lo + unit[:, 0] * (hi - lo)  # noqa: E731
    n0 = min(settings.sobol_size, settings.episodes)
    X = sobol_points(n0, 1, seed)
    Y, _ = run_xts_episodes(mdp, prior, to_beta(X), settings.noise_sd, rng)
    region = init_trust_region(1, 1, float(Y.max()), TrustRegionConfig())
    learned = np.zeros(settings.episodes)

    def fit():
        if no_signal(Y):  # every episode so far on one plateau: the GP cannot say where to look
            return None
        torch.manual_seed(seed + len(Y))
        return fit_gp(X, Y, GPConfig())

    def evaluate(model) -> float:
        best = len(Y) - 1 if model is None else int(np.argmax(posterior_mean_sd(model, X)[0]))
        ret, _ = run_xts_episodes(mdp, prior, to_beta(X[best:best + 1]), settings.noise_sd, eval_rng)
        return float(ret[0])

    model = fit()
    learned[:n0] = evaluate(model)
    for k in range(n0, settings.episodes):
        if model is None:
            unit = sobol_points(k + 1, 1, seed)[k:]  # keep filling the interval
        else:
            center = X[int(np.argmax(Y))]
            bounds = trust_region_bounds(center, snapshot(model, X, Y).lengthscales, region.length)
            unit = propose_batch(cast(str, get_method("turbo-qei").proposer), model, X, Y, 1, settings.optimiser, seed + k,
                                 bounds, center)
        unit = np.clip(unit, 0.0, 1.0)
        ret, _ = run_xts_episodes(mdp, prior, to_beta(unit), settings.noise_sd, rng)
        X, Y = np.concatenate([X, unit]), np.concatenate([Y, ret])
        region = update_trust_region(region, ret, 1)
        model = fit()
        learned[k] = evaluate(model)
        if on_episode is not None:
            on_episode(k)
    return Y, learned, to_beta(X)


def run_q_learning(mdp: ToyMDP, settings: ToyDemoSettings, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Greedy-policy and behaviour returns per episode."""
    agent = QLearner(mdp, settings.q_learning)
    greedy, behaviour = np.zeros(settings.episodes), np.zeros(settings.episodes)
    for k in range(settings.episodes):
        behaviour[k] = agent.run_episode(rng)
        greedy[k] = agent.greedy_return()
    return greedy, behaviour


@with_engine_threads
def _one_repetition(args: tuple[int, ToyDemoSettings, int], on_episode=None) -> dict[str, np.ndarray]:
    number, settings, rep = args
    mdp = toy_mdp(number)
    seed = lambda stream: round_seed(settings.seed, rep, number, stream)  # noqa: E731
    bots, bots_learned, bots_beta = run_bots(mdp, settings, seed(STREAM_BOTS) % 2**31,
                                             np.random.default_rng(seed(STREAM_BOTS)),
                                             np.random.default_rng(seed(STREAM_BOTS_EVAL)), on_episode)
    greedy, behaviour = run_q_learning(mdp, settings, np.random.default_rng(seed(STREAM_Q)))
    ts = run_ts(mdp, settings, np.random.default_rng(seed(STREAM_TS)))
    return {"ts": ts, "ts_as_run": ts, "bots": bots_learned, "bots_as_run": bots, "bots_beta": bots_beta,
            "q_learning": greedy, "q_learning_as_run": behaviour}


@dataclass
class ToyDemoResult:
    """Per-episode returns ``(reps, episodes)`` of every method, and their summary."""

    mdp: int
    optimal: float
    settings: ToyDemoSettings
    curves: dict[str, np.ndarray]

    def late_scores(self, name: str) -> np.ndarray:
        """Mean return over the last 20% of episodes, one value per repetition."""
        c = self.curves[name]
        k = max(1, int(round(0.2 * c.shape[1])))
        return c[:, -k:].mean(axis=1)

    def _mean_se(self, name: str) -> dict[str, float]:
        m = MeanSE.of(self.late_scores(name))
        return {"mean": m.mean, "se": m.se}

    def summary(self) -> dict:
        """``{"mdp", "optimal", "methods": {"ts"|"bots"|"q_learning": {"mean", "se", ...}}, ...}``."""
        methods = {}
        for name in METHOD_NAMES:
            as_run = self._mean_se(f"{name}_as_run")
            methods[name] = {**self._mean_se(name), "as_run_mean": as_run["mean"], "as_run_se": as_run["se"]}
        for m in methods.values():
            m["fraction_of_optimal"] = m["mean"] / self.optimal
        return {"mdp": self.mdp, "optimal": self.optimal, "methods": methods, "episodes": self.settings.episodes,
                "reps": self.settings.repetitions, "seed": self.settings.seed,
                "score": ("mean return over the last 20% of episodes of the policy each method has learned by then: "
                          "TS its carried posterior (= its episodes), BOTS its recommended bias, Q-learning its greedy "
                          "policy; as_run = the returns of the episodes actually run, exploration included")}


def toy_mdp_demo(number: int, settings: ToyDemoSettings = ToyDemoSettings(), workers: int | None = None,
                 on_progress=None) -> ToyDemoResult:
    """Run the demonstration on MDP ``number`` (1, 2 or 3); repetitions run in worker processes.

    With ``on_progress(repetition, episode)`` the repetitions run one after another in this process
    and it is called after every BOTS episode (the slow part); it may raise to stop the run.
    """
    mdp = toy_mdp(number)
    jobs = [(number, settings, r) for r in range(settings.repetitions)]
    if on_progress is None:
        reps = map_in_processes(_one_repetition, jobs, workers)
    else:
        reps = [_one_repetition(job, lambda k, r=job[2]: on_progress(r, k)) for job in jobs]
    curves = {name: np.stack([r[name] for r in reps]) for name in reps[0]}
    return ToyDemoResult(number, mdp.optimal_return(), settings, curves)
