"""Figures of merit of a run (pure numpy): attenuation, convergence time, divergence.

All take the error e and the disturbance d (the error without control) as (T, K) arrays of the
control phase (sample 0 = start of control) and average over the K sensors. Attenuation is
10 log10(P_d / P_e): positive = the vibration is reduced (until 2026-12-22 these functions
returned 10 log10(P_e / P_d), and the sign differed between commands).
"""

from __future__ import annotations

import numpy as np

from avc_common.run_tail import SUMMARY_WINDOW_S
from avc_common.runaway import at_limit_fraction, growth, runaway

#: A run has diverged when |e| exceeds this multiple of max |d| (or any value is non-finite),
#: or when it ran away against the drive limit (:func:`ran_away`).
DIVERGENCE_FACTOR = 1000.0


def attenuation_db(e: np.ndarray, d: np.ndarray, tail: float = 0.2) -> float:
    """10 log10(mean d^2 / mean e^2) over the last ``tail`` fraction of the samples [dB]:
    positive = reduced (the sign of every attenuation of the project)."""
    start = round(len(e) * (1.0 - tail))
    pe = float(np.mean(np.square(e[start:])))
    pd = float(np.mean(np.square(d[start:])))
    if pd == 0.0:
        return float('nan')
    if pe == 0.0:
        return float('inf')
    return 10.0 * np.log10(pd / pe)


def sliding_attenuation_db(e: np.ndarray, d: np.ndarray, window: int) -> np.ndarray:
    """Attenuation (positive = reduced) over a sliding window of ``window`` samples, one value
    per window end [dB].

    Entry m covers samples m .. m + window - 1.
    """
    ce = np.concatenate(([0.0], np.cumsum(np.sum(np.square(e), axis=1))))
    cd = np.concatenate(([0.0], np.cumsum(np.sum(np.square(d), axis=1))))
    pe = ce[window:] - ce[:-window]
    pd = cd[window:] - cd[:-window]
    with np.errstate(divide='ignore', invalid='ignore'):
        return 10.0 * np.log10(pd / np.maximum(pe, 0.0))


def time_to_db(e: np.ndarray, d: np.ndarray, fs: float, level_db: float = 20.0,
               window_s: float = 0.01) -> float | None:
    """First time [s] (window end) at which the sliding attenuation reaches ``level_db``
    (attenuation >= level_db, positive = reduced).

    None if it never does.
    """
    window = max(1, round(window_s * fs))
    if len(e) < window:
        return None
    att = sliding_attenuation_db(e, d, window)
    hits = np.flatnonzero(att >= level_db)
    return None if len(hits) == 0 else float((hits[0] + window) / fs)


def diverged(e: np.ndarray, d: np.ndarray, factor: float = DIVERGENCE_FACTOR) -> bool:
    """True if e has a non-finite value or |e| exceeds ``factor`` x max |d|."""
    if not np.all(np.isfinite(e)):
        return True
    bound = factor * float(np.max(np.abs(d))) if d.size else np.inf
    return bool(np.max(np.abs(e), initial=0.0) > bound)


def ran_away(e: np.ndarray, d: np.ndarray, u: np.ndarray, drive_limit: float,
             w_norm: np.ndarray, frame: int, fs: float) -> bool:
    """The loop running away against the drive limit over the run's last
    ``SUMMARY_WINDOW_S`` (avc_common.runaway: e above d, the drive at its limit in >= 10 % of
    the samples, ||W|| still growing): the part of "diverged" that |e| > 1000 max |d| cannot
    see once the drive clips. ``w_norm`` holds ||W|| per frame of ``frame`` samples."""
    n = min(round(SUMMARY_WINDOW_S * fs), len(e))
    if n < 1 or not d.size:
        return False
    p_e, p_d = float(np.mean(e[-n:] ** 2)), float(np.mean(d[-n:] ** 2))
    frames = -(-n // max(frame, 1))  # whole frames, as the driver's LimitTail keeps them
    return runaway(p_e, p_d, at_limit_fraction(u[-frames * frame:], drive_limit),
                   growth(w_norm, frames))


def to_db(power_ratio: float) -> float:
    """10 log10 of a power ratio, -inf for 0."""
    return float('-inf') if power_ratio <= 0 else float(10.0 * np.log10(power_ratio))
