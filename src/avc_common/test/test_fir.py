"""Tests of the tap-delay line (block FIR filtering and correlation windows)."""

import numpy as np
import pytest
from scipy.signal import lfilter

from avc_common.fir import TapDelayLine, fir_apply


@pytest.mark.parametrize('frames', [[1] * 40, [7, 7, 7, 19], [40], [3, 1, 30, 6]])
def test_windows_equal_lagged_samples_for_any_partition(frames):
    rng = np.random.default_rng(1)
    x = rng.standard_normal((sum(frames), 3))
    line = TapDelayLine(3, 5)
    start = 0
    for n in frames:
        win = line.push(x[start:start + n])
        assert win.shape == (n, 3, 5)
        for row in range(n):
            for lag in range(5):
                t = start + row - lag
                expected = x[t] if t >= 0 else np.zeros(3)
                np.testing.assert_array_equal(win[row, :, lag], expected)
        start += n


def test_fir_apply_matches_lfilter_mimo():
    rng = np.random.default_rng(2)
    x = rng.standard_normal((200, 2))
    h = rng.standard_normal((3, 2, 8))  # 3 outputs from 2 inputs
    line = TapDelayLine(2, 8)
    out = np.concatenate([fir_apply(line.push(x[a:a + 13]), h) for a in range(0, 200, 13)])
    for m in range(3):
        ref = sum(lfilter(h[m, c], 1.0, x[:, c]) for c in range(2))
        np.testing.assert_allclose(out[:, m], ref, atol=1e-12)


def test_single_tap_line_and_bad_sizes():
    line = TapDelayLine(1, 1)
    win = line.push(np.array([[2.0], [3.0]]))
    np.testing.assert_array_equal(win[:, 0, 0], [2.0, 3.0])
    with pytest.raises(ValueError, match='taps >= 1'):
        TapDelayLine(1, 0)
