"""TuRBO's Thompson sampling: the GP sampled on perturbed Sobol candidates in the trust region (TuRBO(TS))."""

from __future__ import annotations

import numpy as np

from ..acquisition import propose_thompson
from ..strategy import BOStrategy, ProposalContext


class TuRBOThompson(BOStrategy):
    key = "thompson"

    def propose(self, ctx: ProposalContext, lower, upper, center, incumbent, split) -> np.ndarray:
        return propose_thompson(ctx.model, ctx.X, incumbent, lower, upper, center, ctx.size, ctx.optimiser, ctx.seed)


STRATEGY = TuRBOThompson()
