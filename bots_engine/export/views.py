"""What the dashboard draws, computed here so that the app holds no method logic.

* :class:`RoundView` - one round as every chart sees it, built the same way from a simulated run
  (:func:`round_views`) and from a real study's store (:func:`store_round_views`).
* GP posterior views from a :class:`~bots_engine.optimisation.gp.GPSnapshot` (rebuilt with its
  fitted hyperparameters, no refit): :func:`best_point`, :func:`posterior_slices` (mean and sd
  along one-dimensional slices through a point, one per parameter) and :func:`posterior_surface`
  (a two-parameter grid through that point).
* :func:`store_final_gp` - the GP a real study's recommendation is read from, after its last
  recorded round.

Posterior values are the *latent* expected return (no observation noise), in return units.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import StudyConfig
from ..optimisation.gp import GPSnapshot, gp_from_snapshot, posterior_mean_sd
from ..optimisation.space import ParameterSpace, make_space
from ..study.core import TrustRegionView


@dataclass
class RoundView:
    """One round: its proposal (parameters, GP, trust region) and, once run, its participants' outcomes."""

    round_index: int
    phase: str
    size: int
    first_slot: int
    values: np.ndarray | None  # (B, d) parameter values; None for MRT / TS / deep-RL rounds
    returns: np.ndarray | None  # (B,) once the round has data
    disengaged: np.ndarray | None  # (B,) bool
    gp: GPSnapshot | None  # the GP that proposed this round
    trust_region: TrustRegionView | None  # the trust region this round was proposed in
    details: dict = field(default_factory=dict)  # what the method's strategy recorded of this round

    @property
    def has_data(self) -> bool:
        return self.returns is not None

    @property
    def mean_return(self) -> float | None:
        return None if self.returns is None else float(np.mean(self.returns))


def round_views(rounds: list) -> list[RoundView]:
    """Views of simulated rounds (:class:`~bots_engine.study.results.RoundResult` objects)."""
    out = []
    for r in rounds:
        p = r.proposal
        out.append(RoundView(p.round_index, p.phase, p.size, p.first_slot, p.values, r.trajectory.returns,
                             r.trajectory.disengaged, p.gp, p.trust_region, p.details))
    return out


def store_round_views(db_path: str | Path) -> tuple[StudyConfig, list[RoundView]]:
    """The config and every proposed round of a real study's store (a pending round has no returns)."""
    from ..storage.access import require
    from ..storage.store import StudyStore

    with StudyStore.open(db_path, readonly=True) as store:
        require(store, "read")
        config = store.study().config
        data: dict[int, list[tuple]] = {}
        for rnd, value, gone in store.query(
                "SELECT round_index, return_value, disengaged FROM returns ORDER BY slot"):
            data.setdefault(int(rnd), []).append((float(value), bool(gone)))
        views = []
        for row in store.rounds():
            p = store.proposal(row.round_index)
            got = data.get(row.round_index)
            returns = None if got is None else np.array([v for v, _ in got])
            gone = None if got is None else np.array([g for _, g in got])
            views.append(RoundView(row.round_index, row.phase, row.size, row.first_slot, p.values, returns, gone,
                                   p.gp, p.trust_region, p.details))
    return config, views


def store_final_gp(db_path: str | Path) -> GPSnapshot | None:
    """The GP of the study's recommendation after its last recorded round (None without BO data)."""
    from ..storage.access import require
    from ..storage.store import StudyStore
    from ..study.core import Study
    from ..study.simulated import final_gp_snapshot

    with StudyStore.open(db_path, readonly=True) as store:
        require(store, "read")
        state = store.latest_state()
    if state is None:
        return None
    return final_gp_snapshot(Study.from_state_dict(state))


def cumulative_average(views: list[RoundView]) -> list[float]:
    """Study-average return over every participant of the rounds so far, after each round with data."""
    total, count, out = 0.0, 0, []
    for v in views:
        if v.returns is None:
            break
        total += float(np.sum(v.returns))
        count += v.returns.size
        out.append(total / count)
    return out


def best_point(snap: GPSnapshot) -> np.ndarray:
    """The evaluated point (unit cube) with the highest GP posterior mean - the recommendation rule."""
    mean, _ = posterior_mean_sd(gp_from_snapshot(snap), snap.train_x)
    return snap.train_x[int(np.argmax(mean))].copy()


def posterior_slices(snap: GPSnapshot, space: ParameterSpace, center_unit: np.ndarray | None = None,
                     points: int = 60) -> list[dict]:
    """For each parameter, the posterior along a line through ``center_unit`` (default :func:`best_point`).

    One dict per parameter: ``name``, ``x`` (``points`` values in parameter units), ``mean``, ``sd``,
    ``center`` (the slice point's value of that parameter) and ``center_mean`` / ``center_sd``.
    """
    model = gp_from_snapshot(snap)
    center = best_point(snap) if center_unit is None else np.asarray(center_unit, dtype=float)
    grid = np.linspace(0.0, 1.0, int(points))
    c_mean, c_sd = posterior_mean_sd(model, center[None])
    center_values = space.from_unit(center)
    out = []
    for j, name in enumerate(space.names):
        x = np.repeat(center[None], grid.size, axis=0)
        x[:, j] = grid
        mean, sd = posterior_mean_sd(model, x)
        out.append({"name": name, "label": space.labels[j],
                    "x": space.lower[j] + grid * (space.upper[j] - space.lower[j]), "mean": mean,
                    "sd": sd, "center": float(center_values[j]), "center_mean": float(c_mean[0]),
                    "center_sd": float(c_sd[0])})
    return out


def posterior_surface(snap: GPSnapshot, space: ParameterSpace, i: int, j: int, center_unit: np.ndarray | None = None,
                      points: int = 40) -> dict:
    """Posterior mean and sd on a ``points x points`` grid over parameters ``i`` (x) and ``j`` (y).

    The other parameters are held at ``center_unit`` (default :func:`best_point`). Returns ``x``,
    ``y`` (parameter units), ``mean`` and ``sd`` of shape ``(len(y), len(x))``, and ``names``.
    """
    if i == j:
        raise ValueError("choose two different parameters")
    model = gp_from_snapshot(snap)
    center = best_point(snap) if center_unit is None else np.asarray(center_unit, dtype=float)
    g = np.linspace(0.0, 1.0, int(points))
    gx, gy = np.meshgrid(g, g)  # (ny, nx)
    x = np.repeat(center[None], gx.size, axis=0)
    x[:, i] = gx.ravel()
    x[:, j] = gy.ravel()
    mean, sd = posterior_mean_sd(model, x)
    return {"x": space.lower[i] + g * (space.upper[i] - space.lower[i]),
            "y": space.lower[j] + g * (space.upper[j] - space.lower[j]),
            "mean": mean.reshape(gx.shape), "sd": sd.reshape(gx.shape), "names": (space.names[i], space.names[j]),
            "labels": (space.labels[i], space.labels[j])}


def evaluated_points(views: list[RoundView], up_to_round: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Parameter values ``(n, d)``, round index ``(n,)`` and return ``(n,)`` of every evaluated point.

    Only rounds with data and parameter values count, and only up to ``up_to_round`` (inclusive).
    """
    vals, rnd, ret = [], [], []
    for v in views:
        if up_to_round is not None and v.round_index > up_to_round:
            break
        if v.values is None or v.returns is None:
            continue
        vals.append(v.values)
        rnd.append(np.full(v.size, v.round_index))
        ret.append(v.returns)
    if not vals:
        return np.zeros((0, 0)), np.zeros(0, dtype=int), np.zeros(0)
    return np.concatenate(vals), np.concatenate(rnd), np.concatenate(ret)


def space_of(config: StudyConfig) -> ParameterSpace:
    return make_space(config.policy)


def best_so_far(views: list[RoundView]) -> tuple[list[int], np.ndarray]:
    """After each round with parameter values and data: that round's index and the best observed point so far."""
    best_value, best, rounds, out = -np.inf, None, [], []
    for v in views:
        if v.values is None or v.returns is None:
            continue
        k = int(np.argmax(v.returns))
        if v.returns[k] > best_value:
            best_value, best = float(v.returns[k]), v.values[k]
        rounds.append(v.round_index)
        out.append(best)
    return rounds, (np.array(out) if out else np.zeros((0, 0)))
