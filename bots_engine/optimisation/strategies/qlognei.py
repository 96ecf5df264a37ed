"""q-log noisy expected improvement (a modern noise-aware variant, reported beside the paper's methods)."""

from __future__ import annotations

import numpy as np

from ..acquisition import propose_qlognei
from ..strategy import BOStrategy, ProposalContext


class QLogNEI(BOStrategy):
    key = "qlognei"

    def propose(self, ctx: ProposalContext, lower, upper, center, incumbent, split) -> np.ndarray:
        return propose_qlognei(ctx.model, ctx.X, incumbent, lower, upper, center, ctx.size, ctx.optimiser, ctx.seed)


STRATEGY = QLogNEI()
