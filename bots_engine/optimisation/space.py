"""The xTS parameter spaces searched by BO, mapped linearly to and from the unit cube (docs/method.md §4).

* ``beta``         - ``[beta_1, beta_2, beta_3]`` (``beta_0 = 0`` always)
* ``beta+sigma``   - adds one shared reward-noise sd ``sigma_Y``
* ``beta+sigma_a`` - adds per-action sds ``[sigma_Y0 .. sigma_Y3]``

:meth:`ParameterSpace.xts_settings` turns parameter vectors into the ``beta (n, 4)`` and
``noise_sd (n, 4)`` arrays the sampler uses - the same function for Sobol and BO rounds, so a
proposed sigma is always the sigma that is run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import NUM_ACTIONS, PolicyConfig

PARAMETER_LABELS: dict[str, str] = {
    "beta_1": "β₁", "beta_2": "β₂", "beta_3": "β₃", "sigma": "σ_Y",
    **{f"sigma_{a}": f"σ_Y{a}" for a in range(NUM_ACTIONS)},
}
"""The one display name of each parameter (charts, tables, the form); files and TOML keep the plain names."""


def parameter_label(name: str) -> str:
    return PARAMETER_LABELS.get(name, name)


@dataclass(frozen=True)
class ParameterSpace:
    kind: str
    names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    default_noise_sd: float

    @property
    def dim(self) -> int:
        return len(self.names)

    @property
    def labels(self) -> tuple[str, ...]:
        """Display names (``β₁``, ``σ_Y0``, ...) in the order of :attr:`names`."""
        return tuple(parameter_label(n) for n in self.names)

    def from_unit(self, unit: np.ndarray) -> np.ndarray:
        return self.lower + np.clip(np.asarray(unit, dtype=float), 0.0, 1.0) * (self.upper - self.lower)

    def xts_settings(self, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``beta (n, 4)`` and ``noise_sd (n, 4)`` for parameter vectors ``values (n, dim)``."""
        values = np.atleast_2d(np.asarray(values, dtype=float))
        n = values.shape[0]
        beta = np.zeros((n, NUM_ACTIONS))
        beta[:, 1:] = values[:, :3]
        if self.kind == "beta":
            noise = np.full((n, NUM_ACTIONS), self.default_noise_sd)
        elif self.kind == "beta+sigma":
            noise = np.repeat(values[:, 3:4], NUM_ACTIONS, axis=1)
        else:
            noise = values[:, 3:7].copy()
        return beta, noise


def make_space(policy: PolicyConfig) -> ParameterSpace:
    names = ["beta_1", "beta_2", "beta_3"]
    lo = [policy.beta_bounds[0]] * 3
    hi = [policy.beta_bounds[1]] * 3
    if policy.space == "beta+sigma":
        names += ["sigma"]
    elif policy.space == "beta+sigma_a":
        names += [f"sigma_{a}" for a in range(NUM_ACTIONS)]
    extra = len(names) - 3
    lo += [policy.sigma_bounds[0]] * extra
    hi += [policy.sigma_bounds[1]] * extra
    return ParameterSpace(policy.space, tuple(names), np.array(lo), np.array(hi), policy.reward_noise_sd)
