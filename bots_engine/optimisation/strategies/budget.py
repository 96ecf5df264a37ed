"""Budget-aware BOTS (``bots-budget``, docs/method.md §4b): spend what is left of a study on its participants.

Each BO round gives ``(BO participants left after it / all of them) ** explore_power`` of its batch
qEI exploration in the trust region and the rest the maximiser of the GP posterior mean; the trust
region's centre and the incumbent are the GP means (noise-aware); a Gamma prior regularises the GP
noise; the trust region restarts only when enough rounds remain to use it. Its settings are the
``[optimiser.budget_aware]`` section (``BudgetAwareConfig``); the split arithmetic is in
``optimisation/budget.py``.
"""

from __future__ import annotations

from typing import cast

import numpy as np

from ...config import OptimiserConfig
from ..acquisition import propose_qei
from ..budget import BatchSplit, batch_split, exploit_point, restart_allowed
from ..strategy import BOStrategy, ProposalContext


class BudgetAware(BOStrategy):
    key = "budget"
    settings_key = "budget_aware"

    def noise_prior(self, optimiser: OptimiserConfig) -> tuple[float, float] | None:
        ba = optimiser.budget_aware
        return cast("tuple[float, float]", tuple(ba.noise_prior_gamma)) if ba.noise_prior else None

    def centre_by_mean(self, optimiser: OptimiserConfig) -> bool:
        return True

    def incumbent_by_mean(self, optimiser: OptimiserConfig) -> bool:
        return True

    def split(self, ctx: ProposalContext) -> BatchSplit | None:  # BudgetUCB: no split
        return batch_split(ctx.bo_round_sizes, ctx.bo_index, ctx.optimiser.budget_aware.explore_power)

    def allow_restart(self, optimiser: OptimiserConfig, rounds_left: int) -> bool:
        return restart_allowed(rounds_left, optimiser.budget_aware.min_restart_rounds)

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
