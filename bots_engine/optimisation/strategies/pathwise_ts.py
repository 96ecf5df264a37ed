"""Batch Thompson sampling with pathwise posterior samples (BoTorch's ``PathwiseThompsonSampling``).

Each of the round's ``q`` participants gets the maximiser of its own posterior sample path of the
GP in the box - the TuRBO trust region, with the paper's GP, centre and restarts. The ``q`` paths
are drawn once by Matheron's rule (``draw_matheron_paths``, through the acquisition: a
random-feature prior path updated by the data), so a path is a function on the continuous box, not
a sample on a finite candidate set (TuRBO(TS)'s perturbed Sobol points). It is maximised in two
steps:

1. *Search*: all ``q`` paths are evaluated on one shared set of ``ts_candidates`` scrambled Sobol
   points in the box (seeded by the round's seed), and each path keeps its ``num_restarts`` best
   candidates as starting points.
2. *Polish*: L-BFGS-B (``gen_candidates_scipy``, at most ``max_iterations`` iterations) from those
   starts, on the sum over participants of path ``j`` at point ``j`` - a separable objective, so its
   maximiser is each path's own maximiser. Each participant gets the best of its starts and their
   polished points under its own path, so its point is never worse, under its path, than the best
   candidate.

The paths' maximisers are independent of each other, which replaces BoTorch's default - one joint
L-BFGS over all ``q x d`` coordinates from random joint starts - by ``q`` well-started local
searches: faster, and closer to each path's maximum.
"""

from __future__ import annotations

import warnings

import numpy as np
import torch
from botorch.acquisition.thompson_sampling import PathwiseThompsonSampling
from botorch.exceptions.warnings import OptimizationWarning
from botorch.generation.gen import gen_candidates_scipy

from ..acquisition import sobol_points
from ..gp import DTYPE
from ..strategy import BOStrategy, ProposalContext


def path_maximisers(acq: PathwiseThompsonSampling, lower: np.ndarray, upper: np.ndarray, n_candidates: int,
                    starts: int, max_iterations: int, seed: int) -> np.ndarray:
    """Each drawn path's maximiser ``(q, d)`` in ``[lower, upper]``: best Sobol candidates, then L-BFGS-B.

    ``acq`` holds ``q`` paths already drawn (:meth:`PathwiseThompsonSampling.redraw`); path ``j``
    answers for point ``j`` of a batch. ``seed`` seeds the Sobol candidates.
    """
    assert acq.samples is not None and acq.batch_size is not None, "draw the paths first (acq.redraw)"
    q = acq.batch_size
    lo, hi = torch.as_tensor(lower, dtype=DTYPE), torch.as_tensor(upper, dtype=DTYPE)
    n_candidates = max(n_candidates, starts)
    cand = lo + (hi - lo) * torch.as_tensor(sobol_points(n_candidates, lo.shape[0], seed), dtype=DTYPE)  # (N, d)
    with torch.no_grad():
        values = acq.samples(cand).reshape(q, n_candidates)  # every path on every candidate
    best = values.topk(starts, dim=-1).indices  # (q, k): each path's best candidates, best first
    x0 = cand[best].transpose(0, 1).contiguous()  # (k, q, d): restart r gives path j its r-th best candidate
    if max_iterations > 0:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", OptimizationWarning)
            warnings.filterwarnings("ignore", message="Optimization failed", category=RuntimeWarning)
            polished, _ = gen_candidates_scipy(x0, acq, lo, hi, options={"maxiter": max_iterations})
        x = torch.cat([x0, polished.detach().clamp(lo, hi)])  # (2k, q, d)
    else:
        x = x0
    with torch.no_grad():
        own = acq._pathwise_forward(x)  # (2k, q): path j at point j of each restart
    pick = own.argmax(dim=0)  # the objective is separable: the best restart per path
    return x[pick, torch.arange(q)].numpy()


class PathwiseTS(BOStrategy):
    key = "pathwise_ts"

    def propose(self, ctx: ProposalContext, lower, upper, center, incumbent, split) -> np.ndarray:
        acq = PathwiseThompsonSampling(ctx.model)
        acq.redraw(batch_size=ctx.size)  # the q paths, from torch's generator (seeded by propose_in)
        acq.batch_size = ctx.size
        opt = ctx.optimiser
        x = path_maximisers(acq, lower, upper, opt.ts_candidates, opt.num_restarts, opt.max_iterations, ctx.seed)
        return np.clip(x, lower, upper)


STRATEGY = PathwiseTS()
