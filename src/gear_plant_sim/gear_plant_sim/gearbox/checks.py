"""Measurement helpers for the acceptance checks of EXPECTED_RESULTS.md (used by the tests and
by ``bench/gearbox_checks.py``). No expected numbers live here; the callers hold them.

Conventions (EXPECTED_RESULTS.md preamble): 500 rpm, T_l = 5 N m, fs = 10 kHz, R = 4,
n_tau = 16, start from the static equilibrium with u = 0; spectra use the last 0.96 s of a 1.0 s
run (9600 samples, Hann window, amplitude 2|X|/Σw), so every mesh harmonic falls on a bin.
"""

from __future__ import annotations

import time

import numpy as np

from .params import GearboxParams
from .plant import GearboxPlant


def run(
    plant: GearboxPlant, n: int, frame: int = 100, u: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """Step n samples in frames; returns the concatenated extras plus 'error', 'disturbance'."""
    parts: dict[str, list[np.ndarray]] = {}
    i = 0
    while i < n:
        m = min(frame, n - i)
        ui = np.zeros((m, 2)) if u is None else u[i : i + m]
        fr = plant.step(ui)
        for k, v in fr.extras.items():
            parts.setdefault(k, []).append(v)
        parts.setdefault('error', []).append(fr.error)
        if fr.disturbance is not None:
            parts.setdefault('disturbance', []).append(fr.disturbance)
        i += m
    return {k: np.vstack(v) for k, v in parts.items()}


def amplitude_spectrum(x: np.ndarray, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """(f, A): Hann-windowed one-sided amplitude spectrum 2|X|/Σw of each column of x."""
    x = np.atleast_2d(x.T).T
    w = np.hanning(x.shape[0])
    A = 2.0 * np.abs(np.fft.rfft(x * w[:, None], axis=0)) / w.sum()
    return np.fft.rfftfreq(x.shape[0], 1.0 / fs), A


def harmonic_bins(f_m: float, n: int, fs: float, harmonics) -> np.ndarray:
    """FFT bin indices of the mesh harmonics for an n-sample record."""
    return np.rint(np.asarray(harmonics) * f_m * n / fs).astype(int)


def harmonic_amplitudes(x: np.ndarray, fs: float, f_m: float, harmonics) -> np.ndarray:
    """(len(harmonics), channels) line amplitudes at h f_m."""
    _, A = amplitude_spectrum(x, fs)
    return A[harmonic_bins(f_m, x.shape[0], fs, harmonics)]


def top_lines(
    x: np.ndarray, fs: float, count: int, f_min: float = 10.0
) -> list[tuple[float, float]]:
    """The ``count`` largest local spectral peaks (f [Hz], amplitude) of a 1-D record."""
    f, A = amplitude_spectrum(x, fs)
    a = A[:, 0]
    peak = np.zeros(len(a), dtype=bool)
    peak[1:-1] = (a[1:-1] >= a[:-2]) & (a[1:-1] >= a[2:]) & (f[1:-1] >= f_min)
    idx = np.nonzero(peak)[0]
    idx = idx[np.argsort(-a[idx])][:count]
    return [(float(f[i]), float(a[i])) for i in idx]


def steady_run(
    params: GearboxParams | None = None,
    seconds: float = 1.0,
    rpm: float = 500.0,
    frame: int = 100,
    **kw,
) -> tuple[GearboxPlant, dict[str, np.ndarray]]:
    """The standard uncontrolled run from the static equilibrium."""
    plant = GearboxPlant(params=params, rpm=rpm, **kw)
    return plant, run(plant, round(seconds * plant.fs), frame)


def startup_metrics(out: dict[str, np.ndarray], fs: float) -> dict[str, float]:
    """D5: first contact, contact starts (sample grid and sub-step), end of separation, peaks."""
    c = out['contact'][:, 0]
    on = c > 0
    starts = int(on[0]) + int(np.sum(on[1:] & ~on[:-1]))
    gap = np.nonzero(~on)[0]
    return {
        'first_contact_ms': float(np.argmax(on) / fs * 1e3),
        'contact_starts': float(starts),
        'contact_starts_substep': float(out['contact_starts'].sum()),
        'end_separation_ms': float((gap.max() + 1) / fs * 1e3) if len(gap) else 0.0,
        'peak_mesh_force': float(out['mesh_force'].max()),
        'peak_abs_a_s3': float(np.abs(out['sensors'][:, 2]).max()),
    }


def relative_rms_error(a: np.ndarray, ref: np.ndarray) -> float:
    """rms(a − ref)/rms(ref) over all samples and channels."""
    return float(np.sqrt(np.mean((a - ref) ** 2) / np.mean(ref**2)))


def convergence_error(R: int, n_tau: int, ref: np.ndarray, seconds: float = 0.2) -> float:
    """D2–D4: relative rms error of the 4 sensor accelerations against a reference run."""
    _, out = steady_run(seconds=seconds, R=R, n_tau=n_tau, frame=2000)
    return relative_rms_error(out['sensors'], ref)


def real_time_factor(
    frame: int, seconds: float = 1.0, repeats: int = 3, **kw
) -> tuple[float, list[float]]:
    """D7/D8: median (over ``repeats``) of simulated time / wall time for a built plant."""
    plant = GearboxPlant(**kw)
    n = round(seconds * plant.fs)
    u = np.zeros((frame, 2))
    rtfs = []
    run(plant, max(600, frame), frame)  # warm the sample-product cache (kept across reset)
    for _ in range(repeats):
        plant.reset()
        t0 = time.perf_counter()
        done = 0
        while done < n:
            plant.step(u)
            done += frame
        rtfs.append(done / plant.fs / (time.perf_counter() - t0))
    return float(np.median(rtfs)), rtfs
