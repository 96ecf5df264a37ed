"""An honest 95% interval for the mean return at a recommended parameter vector.

Why the GP's own band is not one. The methods' GP (:func:`.gp.fit_gp`, the paper's) bounds its
noise variance only by 1e-6; with the 10-30 points of a study's first rounds the fitted noise
collapses to that floor (measured: in every fit at 10 points, in 45% at 20), so the GP passes
through single participants' noisy returns and its sd at an evaluated point is a few steps - a
"95% interval" of ±2 around a return whose participants vary by ±350. Later in a study the noise is
estimated well, but the recommended point is the *argmax* of the posterior mean over the
evaluated points, and its mean is biased upwards (the winner's curse: by 100-150 at R14 B10), so
``mean ± 1.96 sd`` still covers the truth only about 80% of the time.

What is reported instead (:func:`recommendation_interval`), for the point the method recommends
(which is not changed):

1. a *reporting* GP: the same kernel and priors, its noise variance bounded below by a quarter of
   a difference-based estimate - half the mean squared difference between each evaluated point's
   return and its nearest neighbour's, which the signal can only inflate;
2. a parametric bootstrap of the selection, with the reporting GP's hyperparameters fixed: draw
   the latent returns at the evaluated points from its posterior, add observation noise, recompute
   the posterior mean, take its argmax ``k*`` and record the error ``b = m*[k*] - f[k*]``;
3. the 95% interval of the mean return of participants given these parameters is
   ``[m - q97.5(b), m - q2.5(b)]`` around the reporting GP's posterior mean ``m`` at the point, the
   estimate ``m - mean(b)``; a *new participant's* return adds the observation noise.

Measured (``benchmarks/gp_interval.py``: 60 studies per schedule on seeds not used to choose the
method, the recommended point's true mean from 1000 fresh simulated participants): coverage 92%
right after the Sobol round and 98-100% at the end of R4 B10, R6 B10 and R14 B10 studies, against
2% and 68-87% for the GP's own band. It takes about 0.3 s at 130 points.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import cast

import numpy as np
import torch
from botorch.models.transforms.outcome import Standardize

from ..config import GPConfig
from .gp import DTYPE, fit_gp

NOISE_FLOOR_SHARE = 0.5  # the reporting GP's noise variance is at least this share of the difference estimate
REPLICATES = 500
Z975 = 1.959963984540054


@dataclass(frozen=True)
class ReturnInterval:
    """What is known of the mean return at one parameter vector, in return units (total daily steps)."""

    estimate: float  # the mean return at these parameters, corrected for having picked the best point
    lower: float  # 95% interval of that mean (participants given these parameters, on average)
    upper: float
    new_lower: float  # 95% interval of one new participant's return with these parameters
    new_upper: float
    gp_mean: float  # the methods' GP posterior mean at the point (uncorrected, as the method saw it)
    noise_sd: float  # the reporting model's sd of one participant's return about the mean
    bias: float  # the winner's-curse bias removed from the reporting GP's mean
    points: int  # evaluated points behind it

    def to_dict(self) -> dict:
        return asdict(self)

    def describe(self, digits: int = 1) -> str:
        """``mean return 2,843.2, 95% interval 2,701.0 to 2,981.5 (one new participant: 2,480 to 3,210)``."""
        f = f"{{:,.{digits}f}}".format
        return (f"mean return of participants given these parameters {f(self.estimate)}, 95% interval "
                f"{f(self.lower)} to {f(self.upper)} (one new participant: {f(self.new_lower)} to {f(self.new_upper)})")


def neighbour_noise_variance(train_x: np.ndarray, train_y: np.ndarray) -> float:
    """Half the mean squared return difference between each point and its nearest other point (return units²)."""
    x = np.asarray(train_x, dtype=float)
    y = np.asarray(train_y, dtype=float).reshape(-1)
    dist = ((x[:, None, :] - x[None, :, :]) ** 2).sum(-1)
    np.fill_diagonal(dist, np.inf)
    return float(np.mean((y - y[dist.argmin(axis=1)]) ** 2) / 2.0)


def recommendation_interval(train_x: np.ndarray, train_y: np.ndarray, point: int, gp: GPConfig, seed: int,
                            gp_mean: float | None = None, replicates: int = REPLICATES) -> ReturnInterval | None:
    """The 95% interval of the mean return at evaluated point ``point`` (an index into ``train_x (n, d)``).

    ``gp_mean`` is the methods' GP mean there (kept in the result for reference). None when there
    are fewer than 3 points or every return is the same (nothing to estimate a spread from).
    """
    x = np.asarray(train_x, dtype=float)
    y = np.asarray(train_y, dtype=float).reshape(-1)
    n = y.size
    if n < 3 or float(np.ptp(y)) <= 1e-9 * max(1.0, float(np.abs(y).max())):
        return None
    floor = NOISE_FLOOR_SHARE * neighbour_noise_variance(x, y) / float(np.var(y, ddof=1))  # standardised units
    torch.manual_seed(seed)
    model = fit_gp(x, y, gp, noise_floor=max(floor, 1e-6))
    with torch.no_grad():
        K = model.covar_module(torch.as_tensor(x, dtype=DTYPE)).to_dense().numpy()
        noise = float(model.likelihood.noise.reshape(-1)[0])
        constant = float(model.mean_module.constant.reshape(-1)[0])
        ys = model.train_targets.numpy().reshape(-1)  # standardised returns
        tf = cast(Standardize, model.outcome_transform)  # fit_gp always standardises the outcomes
        shift = float(tf.means.reshape(-1)[0])
        scale = float(tf.stdvs.reshape(-1)[0])
    smoother = np.linalg.solve(K + noise * np.eye(n), K).T  # posterior mean at x = c + S (y - c)
    mean = constant + smoother @ (ys - constant)
    cov = K - smoother @ K
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    root = vecs * np.sqrt(np.clip(vals, 0.0, None))
    rng = np.random.default_rng(seed)
    f = mean[None, :] + rng.standard_normal((replicates, n)) @ root.T  # latent returns at the points
    y_star = f + np.sqrt(noise) * rng.standard_normal((replicates, n))
    m_star = constant + (y_star - constant) @ smoother.T
    pick = m_star.argmax(axis=1)
    rows = np.arange(replicates)
    b = (m_star[rows, pick] - f[rows, pick]) * scale  # the error of the picked point's mean, return units
    m = float(mean[point]) * scale + shift
    estimate = m - float(b.mean())
    latent_sd = float(np.sqrt(max(cov[point, point], 0.0))) * scale
    noise_sd = float(np.sqrt(noise)) * scale
    spread = Z975 * float(np.hypot(latent_sd, noise_sd))
    return ReturnInterval(estimate=estimate, lower=m - float(np.quantile(b, 0.975)), upper=m - float(np.quantile(b, 0.025)),
                          new_lower=estimate - spread, new_upper=estimate + spread,
                          gp_mean=float(m if gp_mean is None else gp_mean), noise_sd=noise_sd, bias=float(b.mean()),
                          points=n)
