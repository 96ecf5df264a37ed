"""Batch acquisitions on the unit cube: Sobol, qEI, qLogNEI and TuRBO's Thompson sampling.

Small typed functions, each proposing ``q`` points in a box ``[lower, upper]`` (the TuRBO trust
region, or the whole cube) - the building blocks of the BO strategies (:mod:`.strategy`, one file
per strategy in ``strategies/``):

* :func:`sobol_points`     - scrambled Sobol points (the Sobol baseline, and every study's round 1)
* :func:`propose_qei`      - q-expected improvement (the paper's BO(qEI) on the cube, TuRBO(qEI) in the region)
* :func:`propose_thompson` - Thompson sampling from the GP on perturbed Sobol candidates in the region (TuRBO(TS))
* :func:`propose_qlognei`  - q-log noisy expected improvement (modern, noise-aware; reported next to
  the paper's methods, never in their place)

``best_f`` of qEI is the best observed return (or GP mean), as in the paper.
"""

from __future__ import annotations

import warnings

import numpy as np
import torch
from botorch.acquisition import qLogNoisyExpectedImprovement
from botorch.exceptions.warnings import BadInitialCandidatesWarning, NumericsWarning, OptimizationWarning
from botorch.generation import MaxPosteriorSampling
from botorch.optim import optimize_acqf
from botorch.sampling import SobolQMCNormalSampler
from torch.quasirandom import SobolEngine

from ..config import OptimiserConfig
from .fast_qei import CachedQExpectedImprovement
from .gp import DTYPE
from .strategy import BatchSplit


def sobol_points(n: int, dim: int, seed: int) -> np.ndarray:
    return SobolEngine(dim, scramble=True, seed=seed).draw(n).to(DTYPE).numpy()


def no_signal(train_y: np.ndarray) -> bool:
    """True when every observed return is the same: the GP then says nothing about where to go.

    (It happens on deterministic problems where every point tried so far sits on one plateau, e.g.
    the toy MDPs.) Callers continue the Sobol sequence instead of optimising a flat acquisition.
    """
    y = np.asarray(train_y, dtype=float)
    return y.size == 0 or float(np.ptp(y)) <= 1e-9 * max(1.0, float(np.abs(y).max()))


def optimise_in_box(acq, lower: np.ndarray, upper: np.ndarray, q: int, cfg: OptimiserConfig) -> np.ndarray:
    """``q`` points ``(q, d)`` maximising the BoTorch acquisition ``acq`` in ``[lower, upper]`` (L-BFGS-B, restarts)."""
    bounds = torch.as_tensor(np.stack([lower, upper]), dtype=DTYPE)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NumericsWarning)
        # raised when the acquisition is 0 at every raw sample (a tiny region); BoTorch then starts at random points
        warnings.simplefilter("ignore", BadInitialCandidatesWarning)
        # L-BFGS stopping "ABNORMAL" on a flat acquisition; BoTorch retries from new starts by itself
        warnings.filterwarnings("ignore", message="Optimization failed", category=RuntimeWarning)
        warnings.simplefilter("ignore", OptimizationWarning)
        cand, _ = optimize_acqf(acq, bounds=bounds, q=q, num_restarts=cfg.num_restarts, raw_samples=cfg.raw_samples,
                                options={"batch_limit": cfg.num_restarts, "maxiter": cfg.max_iterations})
    return cand.detach().numpy()


def propose_qei(model, train_x: np.ndarray, train_y: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                center: np.ndarray | None, q: int, cfg: OptimiserConfig, seed: int) -> np.ndarray:
    """The paper's qEI (plain, not log-space: its successor is offered as ``turbo-qlognei``) in ``[lower, upper]``."""
    acq = CachedQExpectedImprovement(model, best_f=float(np.max(train_y)), q=q, mc_samples=cfg.mc_samples, seed=seed)
    return optimise_in_box(acq, lower, upper, q, cfg)


def propose_qlognei(model, train_x: np.ndarray, train_y: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                    center: np.ndarray | None, q: int, cfg: OptimiserConfig, seed: int) -> np.ndarray:
    """q-log noisy expected improvement over the evaluated points ``train_x``, in ``[lower, upper]``."""
    sampler = SobolQMCNormalSampler(sample_shape=torch.Size([cfg.mc_samples]), seed=seed)
    acq = qLogNoisyExpectedImprovement(model, X_baseline=torch.as_tensor(train_x, dtype=DTYPE), sampler=sampler,
                                       prune_baseline=True, cache_root=False)
    return optimise_in_box(acq, lower, upper, q, cfg)


def propose_thompson(model, train_x: np.ndarray, train_y: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                     center: np.ndarray | None, q: int, cfg: OptimiserConfig, seed: int) -> np.ndarray:
    """TuRBO-TS: perturb a random subset of the centre's coordinates with Sobol points in the region.

    ``center`` defaults to the evaluated point with the best return.
    """
    if center is None:
        center = train_x[int(np.argmax(train_y))]
    dim = center.shape[0]
    n_cand = max(cfg.ts_candidates, q)
    rng = np.random.default_rng(seed)
    pert = lower + (upper - lower) * sobol_points(n_cand, dim, seed)
    prob = min(20.0 / dim, 1.0)
    mask = rng.random((n_cand, dim)) <= prob
    none = np.where(mask.sum(axis=1) == 0)[0]
    mask[none, rng.integers(0, dim, size=len(none))] = True
    cand = np.where(mask, pert, center[None, :])
    torch.manual_seed(seed)
    with torch.no_grad():
        chosen = MaxPosteriorSampling(model=model, replacement=False)(torch.as_tensor(cand, dtype=DTYPE), num_samples=q)
    return chosen.numpy()


def propose_batch(proposer: str, model, train_x: np.ndarray, train_y: np.ndarray, q: int, cfg: OptimiserConfig,
                  seed: int, region: tuple[np.ndarray, np.ndarray] | None, center: np.ndarray | None,
                  split: BatchSplit | None = None) -> np.ndarray:
    """``q`` new points on the unit cube from the strategy ``proposer`` (:mod:`.strategy`) in ``region`` (None: the cube).

    For callers outside a study (the toy MDPs, benchmarks): ``train_y`` is the incumbent basis
    (observed returns, or GP means at the evaluated points); ``split`` the exploit / explore split
    of the budget-aware strategy.
    """
    from .strategy import ProposalContext, get_strategy

    strategy = get_strategy(proposer)
    ctx = ProposalContext(round_index=2, size=q, X=train_x, Y=np.asarray(train_y, dtype=float), model=model,
                          lengthscales=np.ones(train_x.shape[1]), optimiser=cfg, bo_round_sizes=(q,), seed=seed)
    return strategy.propose_in(ctx, region, center, ctx.Y, split)
