"""The loop running away against the drive limit: the second half of "diverged" (pure numpy).

Why: the drive core clips every command at the force limit, so the error of a loop whose W
grows without bound stays bounded and the rule |e| > 1000 max |d| (avc_bringup.metrics) never
fires: the paper's Eriksson baseline replayed on the example bag ended with ||W|| = 7e7, the
drive at +-200 N in every sample of its last 0.5 s, e 48 dB above d, and "diverged False".

Rule (:func:`runaway`), over the run's last ``SUMMARY_WINDOW_S`` (avc_common.run_tail): the
error power is above the uncontrolled one (P_e > P_d: worse than no control), the drive is at
its limit in at least :data:`AT_LIMIT_MIN` of the window's samples, and ||W|| peaks at least
:data:`W_GROWTH_MIN` x higher in the window than anywhere before it (still growing). The
in-process pipeline applies it to its recorded u and ||W||; in a graph the driver reports the
at-limit fraction (:class:`LimitTail`) and the controller the growth (:class:`GrowthTail`) in
their diagnostics, and the launcher's run summary combines them with the plant side's tail.
The trackers keep per frame what the array functions read, so both give the same numbers.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

#: Fraction of the window's samples with the drive at its limit (any actuator).
AT_LIMIT_MIN = 0.1
#: ||W||'s peak in the window over its peak before it.
W_GROWTH_MIN = 1.2


def at_limit_count(u: np.ndarray, limit: float) -> int:
    """Samples of u (N, J) with some actuator at ``limit`` (0 for no finite positive limit)."""
    u = np.asarray(u, dtype=float)
    if not len(u) or not math.isfinite(limit) or limit <= 0:
        return 0
    return int(np.count_nonzero(np.any(np.abs(u.reshape(len(u), -1)) >= limit * (1.0 - 1e-12),
                                       axis=1)))


def at_limit_fraction(u: np.ndarray, limit: float) -> float:
    """Fraction of the samples of u (N, J) with some actuator at ``limit`` (0 for no samples
    or no finite limit)."""
    return at_limit_count(u, limit) / len(u) if len(u) else 0.0


def growth(w_norms: np.ndarray, tail_frames: int) -> float:
    """max ||W|| over the last ``tail_frames`` values over its max before them (1.0 when both
    are 0 or there is no before; inf when only the window's is above 0)."""
    w = np.asarray(w_norms, dtype=float)
    if tail_frames < 1 or len(w) <= tail_frames:
        return 1.0
    before, tail = float(np.max(w[:-tail_frames])), float(np.max(w[-tail_frames:]))
    if not math.isfinite(tail):
        return math.inf
    if before <= 0.0:
        return math.inf if tail > 0.0 else 1.0
    return tail / before


def runaway(p_e: float, p_d: float, at_limit: float, w_growth: float) -> bool:
    """The rule of the module docstring on the window's error and disturbance power, the
    drive's at-limit fraction and ||W||'s growth."""
    return bool(p_e > p_d > 0.0 and at_limit >= AT_LIMIT_MIN and w_growth >= W_GROWTH_MIN)


class LimitTail:
    """The driver's side: samples with the drive at its limit over the last ``keep`` samples."""

    def __init__(self, keep: int) -> None:
        self.keep = max(int(keep), 1)
        self._frames: deque[tuple[int, int]] = deque()
        self._n = self._hits = 0

    def push(self, u: np.ndarray, limit: float) -> None:
        """One drive frame u (N, J) and the binding force limit."""
        n, hits = len(u), at_limit_count(u, limit)
        self._frames.append((n, hits))
        self._n, self._hits = self._n + n, self._hits + hits
        while len(self._frames) > 1 and self._n - self._frames[0][0] >= self.keep:
            a, b = self._frames.popleft()
            self._n, self._hits = self._n - a, self._hits - b

    def fraction(self) -> float:
        """The at-limit fraction of the window (0 before any frame)."""
        return self._hits / self._n if self._n else 0.0


class GrowthTail:
    """The controller's side: ||W|| per frame, its peak before the window and in it."""

    def __init__(self, tail_frames: int) -> None:
        self.tail_frames = max(int(tail_frames), 1)
        self._tail: deque[float] = deque()
        self._before = -math.inf  # max over the frames that left the window

    def push(self, w_norm: float) -> None:
        """||W|| after one frame's update."""
        self._tail.append(float(w_norm))
        if len(self._tail) > self.tail_frames:
            self._before = max(self._before, self._tail.popleft())

    def growth(self) -> float:
        """As :func:`growth` over every frame pushed."""
        if self._before == -math.inf:
            return 1.0
        return growth(np.array([self._before, *self._tail]), len(self._tail))


__all__ = ['AT_LIMIT_MIN', 'W_GROWTH_MIN', 'GrowthTail', 'LimitTail', 'at_limit_count',
           'at_limit_fraction', 'growth', 'runaway']
