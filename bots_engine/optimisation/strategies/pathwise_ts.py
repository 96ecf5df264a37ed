"""Batch Thompson sampling with pathwise posterior samples (BoTorch's ``PathwiseThompsonSampling``).

Each of the round's ``q`` participants gets the maximiser of its own posterior sample path of the
GP in the box - the TuRBO trust region, with the paper's GP, centre and restarts. The ``q`` paths
are drawn once, independently, by Matheron's rule (``draw_matheron_paths``, through the
acquisition: a random-feature prior path updated by the data), so each is a function that can be
evaluated anywhere in the box at little cost. All ``q`` paths are evaluated on one shared set of
``ts_candidates`` scrambled Sobol points in the box (seeded by the round's seed), and participant
``j`` gets the candidate where path ``j`` is largest. The paths are independent, so this is ``q``
separate maximisations done in one tensor product - no joint search over all ``q x d`` coordinates.

(This replaced BoTorch's default - one L-BFGS-B over the sum of the ``q`` paths, all ``q x d``
coordinates at once from random joint starts - which took 1.2-1.4 times bots-budget's seconds per
study at R14 B10. Polishing each path's best candidate by L-BFGS-B to the path's continuous
maximiser was tried as well: it moved more participants onto the box's faces, and on the selection
seeds (study seed 1000, 20 repetitions, the eight cells of ``benchmarks/strategy_quality.py``,
paired by repetition) its study-average return was 17.3 +- 7.8 below the joint optimiser's, the
candidates' maximiser's 1.3 +- 6.0 below; so the candidates' maximiser it is.)
"""

from __future__ import annotations

import numpy as np
import torch
from botorch.acquisition.thompson_sampling import PathwiseThompsonSampling

from ..acquisition import sobol_points
from ..gp import DTYPE
from ..strategy import BOStrategy, ProposalContext


def path_maximisers(acq: PathwiseThompsonSampling, lower: np.ndarray, upper: np.ndarray, n_candidates: int,
                    seed: int) -> np.ndarray:
    """Each drawn path's maximiser ``(q, d)`` among ``n_candidates`` scrambled Sobol points in ``[lower, upper]``.

    ``acq`` holds its ``q`` paths already (:meth:`PathwiseThompsonSampling.redraw`); row ``j`` is
    path ``j``'s. ``seed`` seeds the Sobol points.
    """
    if acq.samples is None or acq.batch_size is None:
        raise ValueError("draw the paths first (acq.redraw)")
    q = acq.batch_size
    cand = lower + (upper - lower) * sobol_points(n_candidates, len(lower), seed)  # (N, d)
    with torch.no_grad():
        values = acq.samples(torch.as_tensor(cand, dtype=DTYPE)).reshape(q, n_candidates)  # every path, every point
    return cand[values.argmax(dim=-1).numpy()]


class PathwiseTS(BOStrategy):
    key = "pathwise_ts"

    def propose(self, ctx: ProposalContext, lower, upper, center, incumbent, split) -> np.ndarray:
        acq = PathwiseThompsonSampling(ctx.model)
        acq.redraw(batch_size=ctx.size)  # the q paths, from torch's generator (seeded by propose_in)
        acq.batch_size = ctx.size
        x = path_maximisers(acq, lower, upper, ctx.optimiser.ts_candidates, ctx.seed)
        return np.clip(x, lower, upper)


STRATEGY = PathwiseTS()
