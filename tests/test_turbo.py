"""TuRBO trust-region state transitions and box (docs/method.md §4)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bots_engine.config import TrustRegionConfig
from bots_engine.optimisation.turbo import (
    TrustRegionState,
    failure_tolerance,
    init_trust_region,
    trust_region_bounds,
    update_trust_region,
)

CFG = TrustRegionConfig()


@pytest.mark.parametrize(
    "dim,batch,expected",
    [(3, 10, 1), (3, 1, 4), (7, 2, 4), (3, 2, 2), (7, 1, 7), (3, 4, 1), (7, 5, 2), (8, 3, 3), (4, 60, 1)],
)
def test_failure_tolerance(dim, batch, expected):
    assert failure_tolerance(dim, batch) == expected
    assert expected == math.ceil(max(4 / batch, dim / batch))
    assert init_trust_region(dim, batch, 1.0, CFG).failure_tolerance == expected


def test_init_state():
    s = init_trust_region(3, 10, 1500.0, CFG)
    assert s.length == 0.8 and s.length_min == 0.5**7 and s.length_max == 1.6
    assert s.success_counter == 0 and s.failure_counter == 0 and s.success_tolerance == 3
    assert s.best_value == 1500.0 and s.restarts == 0 and s.last_outcome == "init"
    assert TrustRegionState.from_dict(s.to_dict()) == s


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_init_requires_finite_best(bad):
    with pytest.raises(ValueError, match="finite best value"):
        init_trust_region(3, 10, bad, CFG)


def test_success_threshold_is_relative():
    s = init_trust_region(3, 10, 1000.0, CFG)
    # 1e-3 * |1000| = 1: 1000.9 is not a success, 1001.5 is
    s1 = update_trust_region(s, np.array([900.0, 1000.9]))
    assert s1.last_outcome == "shrink"  # failure tolerance 1 at d=3, B=10
    assert s1.success_counter == 0
    s2 = update_trust_region(s, np.array([1001.5, 10.0]))
    assert s2.last_outcome == "success" and s2.success_counter == 1 and s2.failure_counter == 0
    assert s2.best_value == 1001.5
    # negative best: the threshold uses |best|
    n = init_trust_region(3, 10, -1000.0, CFG)
    assert update_trust_region(n, np.array([-999.5])).last_outcome != "success"
    assert update_trust_region(n, np.array([-998.0])).last_outcome == "success"


def test_successes_double_the_side_capped_at_max():
    s = init_trust_region(3, 1, 0.0 + 100.0, CFG)  # B=1 -> failure tolerance 4
    best = 100.0
    lengths = []
    for k in range(12):
        best += 10.0
        s = update_trust_region(s, np.array([best]))
        lengths.append(s.length)
        if (k + 1) % 3 == 0:
            assert s.last_outcome == "expand" and s.success_counter == 0
        else:
            assert s.last_outcome == "success" and s.success_counter == (k + 1) % 3
    assert lengths[:3] == [0.8, 0.8, 1.6]
    assert max(lengths) == 1.6  # capped at length_max
    assert s.best_value == pytest.approx(best)
    assert s.restarts == 0


def test_failures_halve_the_side():
    s = init_trust_region(3, 1, 100.0, CFG)  # tolerance 4
    for k in range(1, 4):
        s = update_trust_region(s, np.array([50.0]))
        assert s.last_outcome == "failure" and s.failure_counter == k and s.length == 0.8
    s = update_trust_region(s, np.array([50.0]))
    assert s.last_outcome == "shrink" and s.failure_counter == 0 and s.length == 0.4
    assert s.best_value == 100.0


def test_a_success_resets_the_failure_counter():
    s = init_trust_region(3, 1, 100.0, CFG)
    s = update_trust_region(s, np.array([50.0]))
    s = update_trust_region(s, np.array([50.0]))
    assert s.failure_counter == 2
    s = update_trust_region(s, np.array([200.0]))
    assert s.failure_counter == 0 and s.success_counter == 1
    s = update_trust_region(s, np.array([50.0]))
    assert s.success_counter == 0 and s.failure_counter == 1


def test_restart_below_min_length():
    s = init_trust_region(3, 10, 100.0, CFG)  # tolerance 1: every failing round halves
    lengths = []
    for _ in range(7):
        s = update_trust_region(s, np.array([0.0]))
        lengths.append(s.length)
    np.testing.assert_allclose(lengths, [0.4, 0.2, 0.1, 0.05, 0.025, 0.0125, 0.8])
    assert 0.0125 >= 0.5**7  # 0.8 / 2^6 = 0.0125 is still above the minimum, 0.00625 is below
    assert s.last_outcome == "restart"
    assert s.restarts == 1
    assert s.length == s.length_init
    assert s.success_counter == 0 and s.failure_counter == 0
    assert s.best_value == 100.0  # the data, and so the best value, are kept


def test_best_value_is_running_maximum():
    s = init_trust_region(2, 4, 10.0, CFG)
    for batch, best in [([5.0, 12.0], 12.0), ([11.0], 12.0), ([30.0, 1.0], 30.0)]:
        s = update_trust_region(s, np.array(batch))
        assert s.best_value == best


def test_next_batch_size_updates_failure_tolerance():
    s = init_trust_region(3, 10, 1.0, CFG)
    assert s.failure_tolerance == 1
    s = update_trust_region(s, np.array([2.0]), next_batch_size=1)
    assert s.batch_size == 1 and s.failure_tolerance == 4
    s = update_trust_region(s, np.array([3.0]))
    assert s.batch_size == 1 and s.failure_tolerance == 4


def test_custom_tolerance_and_threshold():
    cfg = TrustRegionConfig(success_tolerance=1, improvement_threshold=0.5, length_init=0.4, length_max=1.0)
    s = init_trust_region(2, 5, 100.0, cfg)
    s = update_trust_region(s, np.array([140.0]))  # +40% < 50%: failure (tolerance ceil(max(4/5, 2/5)) = 1)
    assert s.last_outcome == "shrink" and s.length == 0.2
    s = update_trust_region(s, np.array([250.0]))  # beats 140 by > 70
    assert s.last_outcome == "expand" and s.length == 0.4


def test_trust_region_bounds_scaled_by_lengthscales():
    center = np.array([0.5, 0.5, 0.5])
    lo, hi = trust_region_bounds(center, np.array([1.0, 2.0, 4.0]), 0.4)
    # weights normalised to geometric mean 1: [0.5, 1, 2]
    np.testing.assert_allclose(hi - lo, [0.2, 0.4, 0.8])
    np.testing.assert_allclose((hi + lo) / 2, center)
    # scale invariance of the lengthscales
    lo2, hi2 = trust_region_bounds(center, np.array([10.0, 20.0, 40.0]), 0.4)
    np.testing.assert_allclose(lo2, lo)
    np.testing.assert_allclose(hi2, hi)
    # equal lengthscales -> a cube of side = length
    lo3, hi3 = trust_region_bounds(center, np.ones(3), 0.3)
    np.testing.assert_allclose(hi3 - lo3, 0.3)


def test_trust_region_bounds_clipped_to_unit_cube():
    rng = np.random.default_rng(0)
    for _ in range(50):
        d = int(rng.integers(1, 8))
        center = rng.random(d)
        ls = rng.uniform(0.05, 5.0, d)
        length = float(rng.uniform(0.01, 1.6))
        lo, hi = trust_region_bounds(center, ls, length)
        assert (lo >= 0).all() and (hi <= 1).all() and (lo <= center).all() and (center <= hi).all()
        w = ls / np.exp(np.mean(np.log(ls)))
        np.testing.assert_allclose(lo, np.clip(center - w * length / 2, 0, 1))
        np.testing.assert_allclose(hi, np.clip(center + w * length / 2, 0, 1))
    lo, hi = trust_region_bounds(np.array([0.0, 1.0]), np.array([1.0, 1.0]), 0.8)
    np.testing.assert_allclose(lo, [0.0, 0.6])
    np.testing.assert_allclose(hi, [0.4, 1.0])
