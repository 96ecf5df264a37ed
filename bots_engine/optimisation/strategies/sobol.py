"""Quasi-random search: scrambled Sobol points on the whole cube (the Sobol baseline; every study's round 1).

The study core continues one Sobol sequence for the ``sobol`` method itself (it fits no GP); this
strategy is the same search for callers that propose through a strategy.
"""

from __future__ import annotations

import numpy as np

from ..acquisition import sobol_points
from ..strategy import BOStrategy, ProposalContext


class Sobol(BOStrategy):
    key = "sobol"

    def propose(self, ctx: ProposalContext, lower, upper, center, incumbent, split) -> np.ndarray:
        return sobol_points(ctx.size, ctx.X.shape[1], ctx.seed)


STRATEGY = Sobol()
