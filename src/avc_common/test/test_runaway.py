"""The runaway rule of "diverged" (avc_common.runaway): the array functions the pipeline uses
and the per-frame trackers the driver and controller nodes use give the same figures."""

from __future__ import annotations

import math

import numpy as np
import pytest

from avc_common import runaway as ra


def test_at_limit_fraction_and_growth() -> None:
    u = np.array([[0.0, 200.0], [10.0, -5.0], [-200.0, 0.0], [199.0, 0.0]])
    assert ra.at_limit_fraction(u, 200.0) == 0.5
    assert ra.at_limit_fraction(np.zeros((0, 2)), 200.0) == 0.0
    assert ra.at_limit_fraction(u, math.inf) == 0.0
    assert ra.growth([0.0, 1.0, 2.0, 3.0], 2) == 3.0
    assert ra.growth([0.0, 0.0, 0.0], 2) == 1.0
    assert ra.growth([0.0, 0.0, 1.0], 1) == math.inf
    assert ra.growth([5.0, 4.0], 5) == 1.0  # no frame before the window
    assert ra.runaway(2.0, 1.0, 0.5, 1.5)
    assert not ra.runaway(0.5, 1.0, 0.5, 1.5)  # reduced
    assert not ra.runaway(2.0, 1.0, 0.05, 1.5)  # below the limit
    assert not ra.runaway(2.0, 1.0, 0.5, 1.1)  # W no longer growing


@pytest.mark.parametrize('seed', range(5))
def test_the_trackers_match_the_array_functions(seed: int) -> None:
    rng = np.random.default_rng(seed)
    frames, n, keep = int(rng.integers(5, 40)), int(rng.integers(10, 300)), 5000
    u = np.clip(rng.normal(0.0, 150.0, (frames * n, 2)), -200.0, 200.0)
    w = np.cumsum(rng.exponential(1.0, frames)) * rng.choice([1.0, 0.0], frames, p=[0.8, 0.2])
    lt, gt = ra.LimitTail(keep), ra.GrowthTail(-(-keep // n))
    for f in range(frames):
        lt.push(u[f * n:(f + 1) * n], 200.0)
        gt.push(w[f])
    # the tracker's window is whole frames covering at least `keep` samples
    covered = min(frames, -(-keep // n)) * n
    assert lt.fraction() == pytest.approx(ra.at_limit_fraction(u[-covered:], 200.0))
    assert gt.growth() == ra.growth(w, -(-keep // n))
