"""Tap-delay lines for block FIR filtering and correlation (pure numpy, no rclpy).

Every core of the graph filters multichannel signals by FIR banks and correlates them with an
error, frame by frame. A :class:`TapDelayLine` keeps the last ``taps - 1`` samples of a signal
and, for each new frame of N samples, returns the regressor windows

    win[n, c, l] = x_c(n - l),    n = 0 .. N-1, l = 0 .. taps-1,

so that a FIR bank h of shape (..., C, taps) is applied as one contraction over (c, l) and an
LMS gradient sum_n e(n) x(n - l) is one contraction over n. Samples before the start of the run
are zero. The window is a strided view of one contiguous buffer (no per-sample Python loop).
"""

from __future__ import annotations

import numpy as np


class TapDelayLine:
    """The recent history of a C-channel signal, as regressor windows of ``taps`` samples."""

    def __init__(self, channels: int, taps: int) -> None:
        if channels < 1 or taps < 1:
            raise ValueError('TapDelayLine needs channels >= 1 and taps >= 1, '
                             f'got {channels}, {taps}')
        self.channels = channels
        self.taps = taps
        self._frame_len = 0
        self._buf = np.zeros((channels, taps - 1))  # (C, taps - 1 + N): history, then the frame
        self._index = np.zeros((0, channels, taps), dtype=np.intp)
        self._window = np.zeros((0, channels, taps))

    def push(self, frame: np.ndarray) -> np.ndarray:
        """Append an (N, C) frame; return its (N, C, taps) window, win[n, c, l] = x_c(n - l).

        The window is a new contiguous array (one gather from the buffer).
        """
        n = len(frame)
        hist = self.taps - 1
        if n != self._frame_len:
            self._resize(n)  # moves the last taps - 1 samples to the front of a new buffer
        elif hist:
            self._buf[:, :hist] = self._buf[:, n:]  # keep the last taps - 1 samples
        buf = self._buf
        buf[:, hist:] = frame.T
        self._window = win = buf.take(self._index)
        return win

    def clear(self) -> None:
        """Forget the history: the next frame starts from zeros, as the first one did."""
        self._buf[...] = 0.0

    def window(self) -> np.ndarray:
        """The (N, C, taps) window of the last pushed frame (empty before the first push)."""
        return self._window

    def reset(self) -> None:
        """Forget the history (all past samples zero)."""
        self._buf[...] = 0.0
        self._window = np.zeros((0, self.channels, self.taps))

    def _resize(self, n: int) -> None:
        hist = self.taps - 1
        old = self._buf[:, self._buf.shape[1] - hist:] if hist else self._buf[:, :0]
        self._buf = np.zeros((self.channels, hist + n))
        self._buf[:, :hist] = old
        width = hist + n
        c = np.arange(self.channels)[None, :, None]
        t = hist + np.arange(n)[:, None, None] - np.arange(self.taps)[None, None, :]
        self._index = c * width + t  # flat index into the (C, width) buffer
        self._frame_len = n


class SampleDelay:
    """A C-channel signal delayed by a whole number of samples, frame by frame: push(x) returns
    x(n - delay) for the frame's n (zeros before the start of the run).

    The cores use it for a rig's I/O delay (the frames a drive spends in a DAQ's buffers): a
    secondary-path model z^-D S_hat(z) whose S_hat is the path after those D samples.
    """

    def __init__(self, channels: int, delay: int) -> None:
        if channels < 1 or delay < 0:
            raise ValueError(f'SampleDelay needs channels >= 1 and delay >= 0, got {channels}, '
                             f'{delay}')
        self.channels, self.delay = channels, delay
        self._buf = np.zeros((delay, channels))

    def push(self, frame: np.ndarray) -> np.ndarray:
        """The (N, C) frame delayed: a new contiguous array (the input itself for delay 0)."""
        if not self.delay:
            return frame
        joined = np.concatenate((self._buf, frame))
        n = len(frame)
        self._buf = joined[n:].copy()
        return np.ascontiguousarray(joined[:n])

    def clear(self) -> None:
        """Forget the history: the next frame starts from zeros, as the first one did."""
        self._buf[...] = 0.0


def fir_apply(window: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Apply the FIR bank h (M, C, taps) to an (N, C, taps) window: out[n, m] = sum_cl h x.

    Sums over channels c as a MIMO filter does (out_m = sum_c h_mc * x_c).
    """
    n = window.shape[0]
    return window.reshape(n, -1) @ h.reshape(h.shape[0], -1).T
