"""Micro-randomised trials simulated in a known world: the truth a fit is checked against.

:func:`simulate_mrt` runs ``N`` participants of the JITAI simulator (``environment.jitai``) for
``T`` days with every action drawn with the MRT's probabilities, and returns the decision log as a
:class:`~.data.PanelLog` (or, by :meth:`SimulatedLog.to_csv`, as the CSV a study app would upload: the true
context ``C``, the sensed context ``P`` (probability of context 1) and ``L`` (inferred), habituation
``H`` and disengagement ``D`` before the day's action, the action, its probability, the step count,
and ``disengaged = 1`` on the day a participant left, after which it has no rows). The benchmarks,
the tests and the MRT-size calculation fit such logs.
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np

from ..config import NUM_ACTIONS, DynamicsConfig
from ..environment.jitai import JitaiCohort
from .data import PanelLog, panel_from_rows


@dataclass
class SimulatedLog:
    """A simulated MRT: its ``panel``, its ``rows`` as a study app logs them, and the ``latent`` states it hides
    (``{"H": (N, T), "D": (N, T)}`` before each day's action, NaN after leaving)."""

    panel: PanelLog
    rows: dict[str, np.ndarray]
    latent: dict[str, np.ndarray]

    def to_csv(self, with_latent: bool = True) -> bytes:
        """The log as CSV bytes (the ``H`` and ``D`` columns only when ``with_latent``)."""
        names = ["participant", "day", "C", "P", "L"] + (["H", "D"] if with_latent else []) + [
            "action", "probability", "reward", "disengaged"]
        out = io.StringIO()
        out.write(",".join(names) + "\n")
        data = [self.rows[n] for n in names]
        real = {"P", "H", "D", "probability", "reward"}
        for i in range(len(self.rows["participant"])):
            out.write(",".join(repr(float(v[i])) if n in real else str(int(v[i])) for n, v in zip(names, data)) + "\n")
        return out.getvalue().encode("utf-8")


def simulate_mrt(dynamics: DynamicsConfig, participants: int, days: int, seed: int,
                 probabilities: np.ndarray | None = None) -> SimulatedLog:
    """An MRT of ``participants`` over ``days`` in ``dynamics``, every action drawn with ``probabilities`` (uniform)."""
    rng = np.random.default_rng(seed)
    probs = np.full(NUM_ACTIONS, 1.0 / NUM_ACTIONS) if probabilities is None else np.asarray(probabilities, float)
    cohort = JitaiCohort(dynamics, participants, days, rng)
    rows: dict[str, list] = {k: [] for k in ("participant", "day", "C", "P", "L", "H", "D", "action", "probability",
                                             "reward", "disengaged")}
    ids = np.arange(participants)
    latent = {"H": np.full((participants, days), np.nan), "D": np.full((participants, days), np.nan)}
    for day in range(days):
        active = cohort.active.copy()
        if not active.any():
            break
        h, d, c = cohort.habituation.copy(), cohort.disengagement.copy(), cohort.context.copy()
        p1, inferred = cohort.prob1.copy(), cohort.inferred.copy()
        actions = rng.choice(NUM_ACTIONS, size=participants, p=probs)
        result = cohort.step(actions)
        latent["H"][active, day] = h[active]
        latent["D"][active, day] = d[active]
        for key, values in (("participant", ids), ("day", np.full(participants, day)), ("C", c), ("P", p1),
                            ("L", inferred), ("H", h), ("D", d),
                            ("action", actions), ("probability", probs[actions]), ("reward", result.reward),
                            ("disengaged", result.disengaged.astype(int))):
            rows[key].append(values[active])
    cols = {k: np.concatenate(v) if v else np.zeros(0) for k, v in rows.items()}
    panel = panel_from_rows(cols["participant"], cols["day"], cols["C"], cols["action"], cols["reward"],
                            cols["disengaged"].astype(bool), cols["probability"], days,
                            {"simulated": True, "seed": int(seed), "participants": int(participants), "days": int(days)},
                            cols["P"], cols["L"])
    return SimulatedLog(panel, cols, latent)

