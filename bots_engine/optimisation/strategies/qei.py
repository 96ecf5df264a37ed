"""q-expected improvement (the paper's BO(qEI) on the cube, TuRBO(qEI) in the trust region)."""

from __future__ import annotations

import numpy as np

from ..acquisition import propose_qei
from ..strategy import BOStrategy, ProposalContext


class QEI(BOStrategy):
    key = "qei"

    def propose(self, ctx: ProposalContext, lower, upper, center, incumbent, split) -> np.ndarray:
        return propose_qei(ctx.model, ctx.X, incumbent, lower, upper, center, ctx.size, ctx.optimiser, ctx.seed)


STRATEGY = QEI()
