"""Reference signals for the controller (SPEC §8 "Feedback path").

* Tachometer-synthesised tonal reference: cos and sin of 2π h ψ for each harmonic h, from the
  accumulated mesh phase ψ at the frame's sample instants (exogenous, known before the frame).
* Accelerometer reference: the s1/s2 samples delayed by D samples (default: one frame). The
  control force feeds back into s1/s2 (|S| ≈ 0.095 m/s²/N at 2 f_m, larger than the error paths),
  so this reference is contaminated by the control; use it only with feedback neutralisation.
"""

from __future__ import annotations

import numpy as np


def tacho_reference(
    phase_cycles: np.ndarray, harmonics: tuple[int, ...], gains: np.ndarray | None = None
) -> np.ndarray:
    """(n, 2 H) reference a_h [cos(2π h ψ), sin(2π h ψ)] for h in harmonics; ψ in cycles.

    ``gains`` are the amplitudes a_h (default 1): (H,), or (n, H) per sample (a fade). With a
    filtered-x LMS the adaptation rate of harmonic h scales with a_h², so a_h sets a
    per-harmonic step size; for the Newton step of anc_controller a_h is the order's weight.
    """
    frac = phase_cycles - np.floor(phase_cycles)
    h = np.asarray(harmonics, dtype=np.float64)
    arg = 2.0 * np.pi * ((h[None, :] * frac[:, None]) % 1.0)  # (n, H), one array call each
    if gains is None:
        a = 1.0
    elif np.ndim(gains) == 2:
        a = np.asarray(gains, dtype=float)
    else:
        a = np.asarray(gains, dtype=float)[None, :]
    out = np.empty((len(phase_cycles), 2 * len(harmonics)))
    out[:, 0::2] = a * np.cos(arg)
    out[:, 1::2] = a * np.sin(arg)
    return out


class DelayedReference:
    """History of the reference-sensor samples, served with a delay of D ≥ n samples."""

    def __init__(self, channels: int, delay: int | None) -> None:
        self.channels = channels
        self.delay = delay
        self._hist = np.zeros((0, channels))

    def reset(self) -> None:
        self._hist = np.zeros((0, self.channels))

    def push(self, x: np.ndarray) -> None:
        """Append the frame's reference-sensor samples (n, channels)."""
        keep = max(self.delay or 0, len(x), 1)
        self._hist = np.concatenate([self._hist, x])[-max(keep, 8192) :]

    def get(self, n: int) -> np.ndarray:
        """Samples t − D .. t − D + n − 1 (zeros before the start of the run)."""
        delay = n if self.delay is None else self.delay
        if n > delay:
            raise ValueError(
                f'reference_delay {delay} < frame length {n}: not known before the frame'
            )
        out = np.zeros((n, self.channels))
        H = len(self._hist)
        start = H - delay  # index of sample t − D in the history
        lo = max(start, 0)
        hi = min(start + n, H)
        if hi > lo:
            out[lo - start : hi - start] = self._hist[lo:hi]
        return out
