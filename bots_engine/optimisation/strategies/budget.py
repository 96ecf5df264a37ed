"""Budget-aware BOTS (``bots-budget``, docs/method.md §4b): spend what is left of a study on its participants.

Each BO round gives ``(BO participants left after it / all of them) ** explore_power`` of its batch
qEI exploration in the trust region and the rest the maximiser of the GP posterior mean; the trust
region's centre and the incumbent are the GP means (noise-aware); a Gamma prior regularises the GP
noise; the trust region restarts only when enough rounds remain to use it. Its settings are the
``[optimiser.budget_aware]`` section (``BudgetAwareConfig``, beside the method's spec in
``bots_engine/methods.py``).

Why:
The paper's acquisitions (qEI, TuRBO) chase the best point found; in an adaptive study every
participant is a patient, and the primary metric is their average return. The ``bots-budget``
method splits each BO batch between

* *exploitation* - participants given the maximiser of the GP posterior mean (the noise-aware
  incumbent: the point the model believes is best, not the luckiest observation), and
* *exploration* - the rest, proposed by qEI inside the trust region as in the paper's BOTS,

with the exploration share shrinking as the budget runs out: after this round a fraction ``r`` of
the BO participants remains, and the round explores ``r ** explore_power`` of its batch (the last
round, ``r = 0``, exploits entirely). Counts are allocated cumulatively, so a study of one
participant per round alternates exactly as the schedule says rather than rounding every round
the same way. :func:`restart_allowed` keeps the trust region from restarting when too few rounds
remain to use what a restart would learn.

The split arithmetic is pure functions of plain numbers, plus :func:`exploit_point` on a fitted GP.
"""

from __future__ import annotations

import math
import warnings
from typing import cast

import numpy as np
import torch
from botorch.acquisition import PosteriorMean
from botorch.optim import optimize_acqf

from ...config import BudgetAwareConfig, OptimiserConfig
from ..acquisition import propose_qei
from ..gp import DTYPE
from ..strategy import BatchSplit, BOStrategy, ProposalContext


def explore_share(remaining_share: float, power: float) -> float:
    """Share of a batch that explores when ``remaining_share`` of the BO budget is left after it (0 -> 0)."""
    r = min(1.0, max(0.0, float(remaining_share)))
    return 0.0 if r == 0.0 else r ** float(power)


def batch_split(bo_sizes: list[int] | tuple[int, ...], index: int, power: float) -> BatchSplit:
    """The split of BO round ``index`` (0-based among the BO rounds ``bo_sizes``).

    Cumulative allocation: the rounds up to ``index`` explore ``round(sum of size_j * share_j)``
    participants in all, so batches of one participant follow the schedule's shares on average.
    """
    sizes = [int(b) for b in bo_sizes]
    total = sum(sizes)
    if not 0 <= index < len(sizes) or total <= 0:
        raise ValueError(f"BO round {index} is not one of {len(sizes)} BO rounds")

    def target(upto: int) -> int:
        used, want = 0, 0.0
        for j in range(upto + 1):
            used += sizes[j]
            want += sizes[j] * explore_share((total - used) / total, power)
        return int(math.floor(want + 0.5))

    before = target(index - 1) if index > 0 else 0
    explore = min(sizes[index], max(0, target(index) - before))
    remaining = (total - sum(sizes[: index + 1])) / total
    if remaining == 0.0:
        explore = 0  # the last round exploits, whatever was rounded before it
    return BatchSplit(sizes[index] - explore, explore, remaining)


def restart_allowed(rounds_left: int, min_rounds: int) -> bool:
    """A trust-region restart only pays when at least ``min_rounds`` BO rounds remain to use it."""
    return int(rounds_left) >= int(min_rounds)


def exploit_point(model, train_x: np.ndarray, lower: np.ndarray, upper: np.ndarray, num_restarts: int,
                  raw_samples: int, max_iterations: int) -> np.ndarray:
    """The maximiser ``(d,)`` of the GP posterior mean in ``[lower, upper]`` (unit cube).

    Started from the evaluated points inside the box (the best of them by posterior mean is a
    candidate itself, so the answer is never worse than the best evaluated point in the model's
    eyes) and from ``raw_samples`` random points, refined by L-BFGS-B.
    """
    bounds = torch.as_tensor(np.stack([lower, upper]), dtype=DTYPE)
    acq = PosteriorMean(model)
    inside = np.all((train_x >= lower - 1e-12) & (train_x <= upper + 1e-12), axis=1)
    with torch.no_grad():
        best_seen = None
        if inside.any():
            pts = torch.as_tensor(train_x[inside], dtype=DTYPE)
            means = acq(pts.unsqueeze(1))
            best_seen = train_x[inside][int(torch.argmax(means))]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cand, value = optimize_acqf(acq, bounds=bounds, q=1, num_restarts=num_restarts, raw_samples=raw_samples,
                                    options={"batch_limit": num_restarts, "maxiter": max_iterations})
    point = cand.detach().numpy().reshape(-1)
    if best_seen is not None:
        with torch.no_grad():
            seen = float(acq(torch.as_tensor(best_seen[None, None], dtype=DTYPE)))
        if seen >= float(cast(torch.Tensor, value)):  # botorch types the value as optional; it is set for q=1
            point = best_seen
    return np.clip(point, lower, upper)


class BudgetAware(BOStrategy):
    key = "budget"
    settings_key = "budget_aware"
    explanation = ("Budget-aware BOTS: *exploit* participants were given the GP posterior-mean maximiser in the box, "
                   "*explore* participants qEI points; the exploring share shrinks with the participants left, the "
                   "last round exploits only, and a restart is held off ('hold') when too few rounds remain to use it.")

    def settings(self, optimiser: OptimiserConfig) -> BudgetAwareConfig:
        return cast(BudgetAwareConfig, super().settings(optimiser))

    def noise_prior(self, optimiser: OptimiserConfig) -> tuple[float, float] | None:
        ba = self.settings(optimiser)
        return cast("tuple[float, float]", tuple(ba.noise_prior_gamma)) if ba.noise_prior else None

    def centre_by_mean(self, optimiser: OptimiserConfig) -> bool:
        return True

    def incumbent_by_mean(self, optimiser: OptimiserConfig) -> bool:
        return True

    def split(self, ctx: ProposalContext) -> BatchSplit | None:  # BudgetUCB: no split
        return batch_split(ctx.bo_round_sizes, ctx.bo_index, self.settings(ctx.optimiser).explore_power)

    def allow_restart(self, optimiser: OptimiserConfig, rounds_left: int) -> bool:
        return restart_allowed(rounds_left, self.settings(optimiser).min_restart_rounds)

    def propose(self, ctx: ProposalContext, lower, upper, center, incumbent, split) -> np.ndarray:
        """``split.exploit`` copies of the GP-mean maximiser in the box, then ``split.explore`` qEI points."""
        q, cfg = ctx.size, ctx.optimiser
        split = BatchSplit(0, q, 1.0) if split is None else split
        if split.size != q:
            raise ValueError(f"the split is for {split.size} participants, the batch has {q}")
        parts = []
        if split.exploit:
            point = exploit_point(ctx.model, ctx.X, lower, upper, cfg.num_restarts, cfg.raw_samples, cfg.max_iterations)
            parts.append(np.repeat(point[None], split.exploit, axis=0))
        if split.explore:
            parts.append(propose_qei(ctx.model, ctx.X, incumbent, lower, upper, center, split.explore, cfg, ctx.seed))
        return np.concatenate(parts)


STRATEGY = BudgetAware()
