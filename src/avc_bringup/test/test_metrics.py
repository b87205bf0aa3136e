"""Tests of the figures of merit."""

import numpy as np

from avc_bringup import metrics


def test_attenuation_over_the_tail():
    d = np.ones((100, 1))
    e = np.concatenate((np.ones((80, 1)), np.full((20, 1), 0.1)))
    np.testing.assert_allclose(metrics.attenuation_db(e, d), 20.0)


def test_time_to_db_and_never():
    fs = 1000.0
    d = np.ones((1000, 1))
    e = np.ones((1000, 1))
    e[300:] = 0.05  # 26 dB of attenuation from sample 300 on
    # a 10 ms window (10 samples) reaches 20 dB once it holds 9 quiet samples of 10
    t = metrics.time_to_db(e, d, fs)
    assert t is not None and 0.300 < t <= 0.310
    assert metrics.time_to_db(d, d, fs) is None


def test_divergence():
    d = np.ones((10, 1))
    assert not metrics.diverged(d, d)
    assert metrics.diverged(np.full((10, 1), 1001.0), d)
    e = d.copy()
    e[3] = np.nan
    assert metrics.diverged(e, d)
