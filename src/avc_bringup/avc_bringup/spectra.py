"""Per-harmonic amplitude spectra and attenuation of the gearbox error signals (numpy only).

Convention (the one of /work/shared/plant/EXPECTED_RESULTS.md, "spectra"):

* A steady segment of the signal is taken: the last ``window_s`` seconds, shortened to a whole
  number of mesh periods (the longest n <= window_s fs, among the last 5 % of lengths, for which
  n f_m / fs is closest to an integer); at 500 rpm and fs = 10 kHz a 0.5 s request gives
  4800 samples = 112 periods (1 s: 9600 = 224 periods, as in EXPECTED_RESULTS.md).
* A periodic Hann window w (:func:`hann`) is applied; the single-sided amplitude of the line
  at frequency f is
  A(f) = 2 |sum_n w[n] x[n] exp(-2 pi i f n / fs)| / sum_n w[n]. It is evaluated exactly at
  f = h f_m (a one-frequency DFT), so on a commensurate segment it equals the FFT bin of
  EXPECTED_RESULTS.md (amplitude = 2|X|/sum w) and otherwise it is the Hann-windowed DTFT at the
  line (scalloping loss < 1.5 dB, none on an exact bin).
* Attenuation at harmonic h and sensor k: 20 log10(A_d(h f_m) / max(A_e(h f_m), floor)) [dB],
  e the controlled error and d the uncontrolled twin (same seed, same noise samples, u = 0):
  measured against the noise floor of e (below), so a line cancelled into the sensor noise
  counts as attenuated to the floor, not further (``floor_limited`` in :class:`HarmonicRow`).
* The noise floor near a line is the median amplitude over the bins f_m/8 .. f_m/2 on both sides
  of it (no harmonic there); an attenuation is only meaningful while A_e stays above the floor
  (:func:`harmonic_table` reports both). For white sensor noise of std sigma the Hann amplitude
  of a bin has rms 2 sigma sqrt(sum w^2) / sum w ~ 2.45 sigma / sqrt(n) (median ~ 2.0 sigma /
  sqrt(n)): with sigma = 0.002 m/s^2 and n = 4800, about 6e-5 m/s^2. The noise is the same
  realisation in e and d. A narrow-band adaptive controller also cancels the noise component
  inside a line's bin, so A_e can fall below the floor (e.g. f_m at 500 rpm: a 8.5e-4 m/s^2
  line, A_e = 6e-6 would read 43 dB): the controller then drives the actuators against the
  measurement noise, and the vibration itself is only known to be down to the floor. Such a
  value is reported as the floor-limited figure (21 dB there), the one the acceptance checks
  use; ``raw_attenuation_db`` keeps 20 log10(A_d / A_e).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: Segment lengths searched for whole mesh periods: the last 5 % below the requested length.
SEARCH_FRACTION = 0.05


def hann(n: int) -> np.ndarray:
    """Periodic (DFT-even) Hann window w[k] = 0.5 - 0.5 cos(2 pi k / n): on a segment of whole
    periods the lines of the other harmonics leak exactly nothing into a line's bin."""
    return 0.5 - 0.5 * np.cos(2.0 * np.pi * np.arange(n) / n)


def steady_segment(n_total: int, fs: float, f_m: float, window_s: float) -> slice:
    """The last ``window_s`` seconds of ``n_total`` samples, trimmed to whole mesh periods.

    :returns: a slice of length n <= min(n_total, window_s fs), n chosen among the last 5 % of
        lengths so that n f_m / fs is nearest to an integer (the longest such n).
    """
    n_max = min(n_total, round(window_s * fs))
    if n_max < 8:
        raise ValueError(f'segment of {n_max} samples is too short')
    if f_m <= 0:
        return slice(n_total - n_max, n_total)
    lo = max(8, int(n_max * (1.0 - SEARCH_FRACTION)))
    cand = np.arange(lo, n_max + 1)
    cycles = cand * f_m / fs
    frac = np.abs(cycles - np.round(cycles))
    frac[np.round(cycles) < 1] = np.inf
    best = np.nonzero(frac <= frac.min() + 1e-9)[0][-1]  # the longest of the best lengths
    n = int(cand[best])
    return slice(n_total - n, n_total)


def line_amplitude(x: np.ndarray, f: float | Sequence[float], fs: float) -> np.ndarray:
    """Hann-windowed single-sided amplitude of x at the frequencies f (exact-frequency DFT).

    :param x: (n,) or (n, channels) samples.
    :param f: one frequency or a sequence of frequencies [Hz].
    :returns: (len(f), channels) amplitudes in the units of x (squeezed like the input).
    """
    x = np.asarray(x, dtype=float)
    one_d = x.ndim == 1
    x2 = x[:, None] if one_d else x
    n = len(x2)
    w = hann(n)
    freqs = np.atleast_1d(np.asarray(f, dtype=float))
    k = np.arange(n)
    basis = np.exp(-2j * np.pi * np.outer(freqs, k) / fs) * w  # (F, n)
    amp = 2.0 * np.abs(basis @ x2) / w.sum()
    if one_d:
        amp = amp[:, 0]
    if np.ndim(f) == 0:
        amp = amp[0]
    return amp


def amplitude_spectrum(x: np.ndarray, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """Hann-windowed single-sided amplitude spectrum (frequencies [Hz], (bins, channels)).

    Same scaling as :func:`line_amplitude`: amplitude = 2 |X| / sum w.
    """
    x = np.asarray(x, dtype=float)
    x2 = x[:, None] if x.ndim == 1 else x
    n = len(x2)
    w = hann(n)
    spec = 2.0 * np.abs(np.fft.rfft(x2 * w[:, None], axis=0)) / w.sum()
    freqs = np.fft.rfftfreq(n, 1.0 / fs)
    return freqs, (spec[:, 0] if x.ndim == 1 else spec)


def noise_floor(x: np.ndarray, f: float, f_m: float, fs: float) -> np.ndarray:
    """Median Hann amplitude over the bins f_m/8 .. f_m/2 away from f on both sides."""
    x = np.asarray(x, dtype=float)
    freqs, spec = amplitude_spectrum(x, fs)
    off = np.abs(freqs - f)
    sel = (off >= f_m / 8) & (off <= f_m / 2)
    if not sel.any():
        raise ValueError('segment too short for a noise-floor estimate')
    return np.median(spec[sel], axis=0)


@dataclass(frozen=True)
class HarmonicRow:
    """One line h f_m at one sensor: amplitudes of d and e, attenuation, floor of e."""

    harmonic: int
    frequency_hz: float
    sensor: int
    d_amplitude: float
    e_amplitude: float
    attenuation_db: float
    e_floor: float

    @property
    def floor_limited(self) -> bool:
        """A_e is below the noise floor of e: the attenuation is a lower bound."""
        return self.e_amplitude < self.e_floor

    @property
    def raw_attenuation_db(self) -> float:
        """20 log10(A_d / A_e), not limited by the floor."""
        with np.errstate(divide='ignore', invalid='ignore'):
            return float(20.0 * np.log10(np.float64(self.d_amplitude) / self.e_amplitude))

    def as_dict(self) -> dict[str, float | int | bool]:
        return {'harmonic': self.harmonic, 'frequency_hz': self.frequency_hz,
                'sensor': self.sensor, 'd_amplitude': self.d_amplitude,
                'e_amplitude': self.e_amplitude, 'attenuation_db': self.attenuation_db,
                'e_floor': self.e_floor, 'floor_limited': self.floor_limited,
                'raw_attenuation_db': self.raw_attenuation_db}


def attenuation_db(e: np.ndarray, d: np.ndarray, fs: float, f_m: float,
                   harmonics: Sequence[int] = (1, 2, 3), window_s: float = 0.5) -> np.ndarray:
    """(H, K) attenuation 20 log10(A_d / max(A_e, floor)) at h f_m over the steady segment
    (module doc)."""
    return np.array([[r.attenuation_db for r in row]
                     for row in harmonic_table(e, d, fs, f_m, harmonics, window_s)])


def harmonic_table(e: np.ndarray, d: np.ndarray, fs: float, f_m: float,
                   harmonics: Sequence[int] = (1, 2, 3), window_s: float = 0.5,
                   end: int | None = None) -> list[list[HarmonicRow]]:
    """Rows [h][k] of :class:`HarmonicRow` for the segment ending at sample ``end``.

    :param e: (n, K) controlled error.
    :param d: (n, K) uncontrolled twin (same length).
    :param fs: sample rate [Hz].
    :param f_m: mesh frequency over the segment [Hz].
    :param harmonics: orders h.
    :param window_s: segment length [s] (trimmed to whole mesh periods).
    :param end: last sample (exclusive) of the segment; default the end of the signals.
    """
    e = np.asarray(e, dtype=float)
    d = np.asarray(d, dtype=float)
    if e.shape != d.shape:
        raise ValueError(f'e and d must have the same shape, got {e.shape} and {d.shape}')
    if e.ndim == 1:
        e, d = e[:, None], d[:, None]
    stop = len(e) if end is None else int(end)
    seg = steady_segment(stop, fs, f_m, window_s)
    es, ds = e[seg], d[seg]
    freqs = [h * f_m for h in harmonics]
    a_e = line_amplitude(es, freqs, fs)
    a_d = line_amplitude(ds, freqs, fs)
    rows = []
    for i, h in enumerate(harmonics):
        floor = noise_floor(es, freqs[i], f_m, fs)
        with np.errstate(divide='ignore'):
            att = 20.0 * np.log10(a_d[i] / np.maximum(a_e[i], floor))
        rows.append([HarmonicRow(int(h), float(freqs[i]), k, float(a_d[i, k]), float(a_e[i, k]),
                                 float(att[k]), float(floor[k])) for k in range(e.shape[1])])
    return rows


def attenuation_vs_time(e: np.ndarray, d: np.ndarray, fs: float, f_m: float | np.ndarray,
                        harmonics: Sequence[int] = (1, 2, 3),
                        window_s: float = 0.1, hop_s: float = 0.05) -> tuple[np.ndarray,
                                                                              np.ndarray]:
    """Sliding attenuation [dB] (times [s] of the segment ends, (T, H, K)).

    :param f_m: a mesh frequency, or (n,) the mesh frequency per sample (speed steps): each
        segment uses the frequency at its last sample.
    """
    e = np.asarray(e, dtype=float)
    d = np.asarray(d, dtype=float)
    n_win, hop = round(window_s * fs), round(hop_s * fs)
    f_arr = np.broadcast_to(np.asarray(f_m, dtype=float), (len(e),))
    ends = np.arange(n_win, len(e) + 1, hop)
    out = np.array([attenuation_db(e[:end], d[:end], fs, float(f_arr[end - 1]), harmonics,
                                   window_s) for end in ends])
    return ends / fs, out


def convergence_time(times: np.ndarray, att: np.ndarray, thresholds: np.ndarray,
                     start_s: float = 0.0) -> float | None:
    """First time >= start_s from which every entry of att (T, H, K) stays >= its threshold
    [dB] to the end (thresholds (H,) per harmonic, (H, K) per line, or (T, H, K) per line and
    window); None if never."""
    th = np.asarray(thresholds, dtype=float)
    if th.ndim < 3:
        th = (th[:, None] if th.ndim == 1 else th)[None]
    ok = np.all(att >= th, axis=(1, 2))
    ok &= times >= start_s
    if not ok[-1]:
        return None
    bad = np.nonzero(~ok)[0]
    first = 0 if not len(bad) else bad[-1] + 1
    return float(times[first])


__all__ = [
    'HarmonicRow',
    'amplitude_spectrum',
    'attenuation_db',
    'attenuation_vs_time',
    'convergence_time',
    'hann',
    'harmonic_table',
    'line_amplitude',
    'noise_floor',
    'steady_segment',
]
