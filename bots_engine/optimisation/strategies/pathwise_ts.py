"""Batch Thompson sampling with pathwise posterior samples (BoTorch's ``PathwiseThompsonSampling``).

Each of the round's ``q`` participants gets the maximiser of its own posterior sample path of the
GP - drawn by Matheron's rule (``draw_matheron_paths``: a random-feature prior path updated by the
data), so a path is a function that L-BFGS can maximise over the continuous box rather than a
sample on a finite candidate set (TuRBO(TS)'s perturbed Sobol points). Inside the TuRBO trust
region, with the paper's GP, centre and restarts.
"""

from __future__ import annotations

import numpy as np
from botorch.acquisition.thompson_sampling import PathwiseThompsonSampling

from ..acquisition import optimise_in_box
from ..strategy import BOStrategy, ProposalContext


class PathwiseTS(BOStrategy):
    key = "pathwise_ts"

    def propose(self, ctx: ProposalContext, lower, upper, center, incumbent, split) -> np.ndarray:
        acq = PathwiseThompsonSampling(ctx.model)  # paths drawn from torch's generator, seeded by propose_in
        return optimise_in_box(acq, lower, upper, ctx.size, ctx.optimiser)


STRATEGY = PathwiseTS()
