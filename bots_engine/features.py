"""The observed features of a JITAI participant, one row each: letter, label, help, bounds and where the value comes from.

A design picks the features its policy sees (``dynamics.observed_features``, in order) from
:data:`FEATURES`. Everything that names, checks, observes or shows a feature reads this table:
the config's validation (:data:`FEATURE_NAMES`), the simulator's observation
(``environment.dynamics.observe`` calls each row's :attr:`Feature.value` on the participants'
state), the Gymnasium environment's observation space (:attr:`Feature.low` / :attr:`Feature.high`)
and the dashboard's feature picker (:attr:`Feature.label`). A new feature is one row here (and, if
it needs one, a field of the dynamics state).

Imports nothing of the engine: ``value`` takes the state duck-typed (any object with the fields
of ``environment.dynamics.JitaiState``: arrays of shape ``(N,)`` and the ``day``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Feature:
    """One observed feature.

    ``value(state)`` is its column for the ``N`` participants of a dynamics state, shape ``(N,)``;
    ``low`` / ``high`` bound the values it can take (``high`` may be ``inf``).
    """

    letter: str
    label: str
    help: str
    low: float
    high: float
    value: Callable[[Any], np.ndarray]


FEATURES: tuple[Feature, ...] = (
    Feature("C", "true context", "the participant's true context c (0 or 1) of the day", 0.0, 1.0,
            lambda s: s.context),
    Feature("P", "probability of context 1", "p1, the probability of context 1 given the noisy context feature "
            "(equal to C when the context noise is at most 0.1)", 0.0, 1.0, lambda s: s.prob1),
    Feature("L", "inferred context", "l = argmax p, the context inferred from the noisy context feature",
            0.0, 1.0, lambda s: s.inferred),
    Feature("H", "habituation", "h, up after a message and decaying without one (0..1)", 0.0, 1.0,
            lambda s: s.habituation),
    Feature("D", "disengagement risk", "d, up after a wrong message and down after a correct one; the participant "
            "leaves when it reaches the threshold (0..1)", 0.0, 1.0, lambda s: s.disengagement),
    Feature("S", "step count (last reward)", "s, the step count of the previous day (the last reward)", 0.0, math.inf,
            lambda s: s.steps),
    Feature("T", "day parity", "the day of the study modulo 2 (0 on even days, 1 on odd days)", 0.0, 1.0,
            lambda s: np.full(s.n, s.day % 2)),
)
"""Every feature a design may observe, in the order the dashboard offers them."""

FEATURE_NAMES: tuple[str, ...] = tuple(f.letter for f in FEATURES)
_BY_LETTER: dict[str, Feature] = {f.letter: f for f in FEATURES}


def get_feature(letter: str) -> Feature:
    """The row of feature ``letter``; ``ValueError`` naming the allowed letters for an unknown one."""
    try:
        return _BY_LETTER[letter]
    except (KeyError, TypeError):
        raise ValueError(f"unknown feature {letter!r}; allowed: {', '.join(FEATURE_NAMES)}") from None
