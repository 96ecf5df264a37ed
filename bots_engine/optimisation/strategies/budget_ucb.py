"""Budget-aware qUCB (``bots-ucb``): the exploration weight follows the participants the study has left.

A batch upper confidence bound (BoTorch's ``qUpperConfidenceBound`` estimator, on the cached GP
posterior of :mod:`..fast_qei`) inside the trust region whose
weight ``beta`` shrinks with the budget: after a round that leaves a share ``r`` of the BO
participants, the round uses ``beta = ucb_beta * r ** explore_power`` - broad exploration early,
then the model's best guesses; the last round (``r = 0``) gives every participant the GP-mean
maximiser. Like ``bots-budget`` it centres the trust region and judges improvement on the GP mean,
puts the Gamma prior on the GP noise and restarts only when enough rounds remain (the
``[optimiser.budget_aware]`` settings, ``ucb_beta`` among them).
"""

from __future__ import annotations

import numpy as np

from ..acquisition import optimise_in_box
from ..fast_qei import CachedQUpperConfidenceBound
from ..strategy import BatchSplit, ProposalContext
from .budget import BudgetAware, exploit_point


def ucb_weight(bo_round_sizes: tuple[int, ...], bo_index: int, beta: float, power: float) -> float:
    """``beta * r ** power``, ``r`` the share of the BO participants left after BO round ``bo_index``."""
    total = sum(bo_round_sizes)
    left = total - sum(bo_round_sizes[: bo_index + 1])
    return 0.0 if total <= 0 or left <= 0 else float(beta) * (left / total) ** float(power)


class BudgetUCB(BudgetAware):
    key = "budget_ucb"
    explanation = ("Budget-aware qUCB: each round's exploration weight (*UCB weight*) is `ucb_beta` times the share of "
                   "the BO participants left after it to the power `explore_power`; at weight 0 (the last round) "
                   "every participant gets the GP posterior-mean maximiser in the box.")

    def split(self, ctx: ProposalContext) -> None:
        return None  # the weight, not a split, spends the budget

    def weight(self, ctx: ProposalContext) -> float:
        ba = self.settings(ctx.optimiser)
        return ucb_weight(ctx.bo_round_sizes, ctx.bo_index, ba.ucb_beta, ba.explore_power)

    def details(self, ctx: ProposalContext, split: BatchSplit | None) -> dict:
        return {"ucb_weight": self.weight(ctx)}

    def explain(self, details: dict) -> dict:
        weight = details.get("ucb_weight")
        return {} if not isinstance(weight, (int, float)) else {"UCB weight": float(weight)}

    def propose(self, ctx: ProposalContext, lower, upper, center, incumbent, split) -> np.ndarray:
        cfg = ctx.optimiser
        weight = self.weight(ctx)
        if weight <= 0.0:
            point = exploit_point(ctx.model, ctx.X, lower, upper, cfg.num_restarts, cfg.raw_samples, cfg.max_iterations)
            return np.repeat(point[None], ctx.size, axis=0)
        acq = CachedQUpperConfidenceBound(ctx.model, beta=weight, q=ctx.size, mc_samples=cfg.mc_samples, seed=ctx.seed)
        return optimise_in_box(acq, lower, upper, ctx.size, cfg)


STRATEGY = BudgetUCB()
