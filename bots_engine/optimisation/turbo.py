"""TuRBO trust-region state and its update rules (Eriksson et al. 2019; docs/method.md §4).

The state lives in this one dataclass - failure tolerance included - and every transition is the
pure function :func:`update_trust_region`, so the region really shrinks, expands and restarts:

* success: the round's best return beats the best so far by more than
  ``improvement_threshold * |best|``; ``success_tolerance`` successes in a row double the side
  (capped at ``length_max``);
* failure: any other round; ``failure_tolerance = ceil(max(4 / B, d / B))`` failures in a row halve
  the side;
* restart: when the side falls below ``length_min`` it is reset to ``length_init`` with fresh
  counters (``restarts`` counts them). The GP data are kept - in a budget-limited study every
  participant is too precious to throw away - and the region is recentred on the best point.
  The budget-aware method may forbid a restart that cannot pay off in the rounds left
  (``allow_restart``): the side then holds at ``length_min``.

``best_value`` is initialised from the data before the first TuRBO round (the Sobol round), never
left undefined.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np

from ..config import TrustRegionConfig


@dataclass(frozen=True)
class TrustRegionState:
    dim: int
    batch_size: int
    length: float
    length_init: float
    length_min: float
    length_max: float
    success_counter: int
    success_tolerance: int
    failure_counter: int
    failure_tolerance: int
    improvement_threshold: float
    best_value: float
    restarts: int = 0
    last_outcome: str = "init"  # init | success | failure | expand | shrink | restart | hold

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "TrustRegionState":
        return cls(**data)


def failure_tolerance(dim: int, batch_size: int) -> int:
    return int(math.ceil(max(4.0 / batch_size, float(dim) / batch_size)))


def init_trust_region(dim: int, batch_size: int, best_value: float, cfg: TrustRegionConfig) -> TrustRegionState:
    if not math.isfinite(best_value):
        raise ValueError("TuRBO needs a finite best value from the rounds before it")
    return TrustRegionState(
        dim=dim, batch_size=batch_size, length=cfg.length_init, length_init=cfg.length_init, length_min=cfg.length_min,
        length_max=cfg.length_max, success_counter=0, success_tolerance=cfg.success_tolerance, failure_counter=0,
        failure_tolerance=failure_tolerance(dim, batch_size), improvement_threshold=cfg.improvement_threshold,
        best_value=float(best_value),
    )


def update_trust_region(state: TrustRegionState, round_returns: np.ndarray,
                        next_batch_size: int | None = None, allow_restart: bool = True) -> TrustRegionState:
    """The state after a round whose returns are ``round_returns``.

    ``allow_restart=False`` (the budget-aware method, when too few rounds remain to use a restart)
    holds the side at ``length_min`` instead of restarting (``last_outcome`` ``"hold"``).
    """
    y_best = float(np.max(round_returns))
    if y_best > state.best_value + state.improvement_threshold * abs(state.best_value):
        s, f, outcome = state.success_counter + 1, 0, "success"
    else:
        s, f, outcome = 0, state.failure_counter + 1, "failure"
    length, restarts = state.length, state.restarts
    if s >= state.success_tolerance:
        length, s, outcome = min(2.0 * length, state.length_max), 0, "expand"
    elif f >= state.failure_tolerance:
        length, f, outcome = length / 2.0, 0, "shrink"
    if length < state.length_min and not allow_restart:
        length, outcome = state.length_min, "hold"
    elif length < state.length_min:
        length, s, f, restarts, outcome = state.length_init, 0, 0, restarts + 1, "restart"
    batch = state.batch_size if next_batch_size is None else int(next_batch_size)
    return replace(state, length=length, success_counter=s, failure_counter=f, best_value=max(state.best_value, y_best),
                   restarts=restarts, last_outcome=outcome, batch_size=batch,
                   failure_tolerance=failure_tolerance(state.dim, batch))


def trust_region_bounds(center: np.ndarray, lengthscales: np.ndarray, length: float) -> tuple[np.ndarray, np.ndarray]:
    """Box around ``center`` stretched by ARD lengthscales normalised to geometric mean 1, clipped to the cube."""
    w = np.asarray(lengthscales, dtype=float).reshape(-1)
    w = w / w.mean()
    w = w / np.prod(np.power(w, 1.0 / len(w)))
    lower = np.clip(center - w * length / 2.0, 0.0, 1.0)
    upper = np.clip(center + w * length / 2.0, 0.0, 1.0)
    return lower, upper
