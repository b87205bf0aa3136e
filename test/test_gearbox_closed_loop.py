"""Closed loop on the gearbox plant (issue 4, in-process) and the per-harmonic spectra.

500 rpm, 5 N m, sensor noise 0.002 m/s^2, tacho reference at 1, 2, 3 f_m, 2 actuators x 2 error
sensors (s3, s4), avc_bringup.presets.gearbox_three_orders_config. Each method runs 2 s at 500 rpm
and then 2 s at 1000 rpm (one run, speed step at 2 s); the attenuation is measured on the last
0.5 s before the step and the last 0.5 s of the run (avc_bringup.spectra convention).
"""

from __future__ import annotations

import functools
import os

import numpy as np
import pytest

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

from avc_bringup import spectra
from avc_bringup.pipeline import RunResult, run
from avc_bringup.presets import gearbox_three_orders_config

pytest.importorskip('gear_plant_sim.gearbox')

FS = 10_000.0
STEP_S = 2.0
#: minimum attenuation [dB] at f_m, 2 f_m, 3 f_m (issue 4)
REQUIRED = np.array([20.0, 30.0, 20.0])


@functools.lru_cache(maxsize=4)
def _step_run(method: str) -> RunResult:
    cfg = gearbox_three_orders_config(method=method, duration_s=2 * STEP_S,
                             speed_steps=((STEP_S, 1000.0),))
    return run(cfg, progress=False)


def _attenuation(result: RunResult, rpm: float, end: int) -> np.ndarray:
    f_m = 28 * rpm / 60.0
    return spectra.attenuation_db(result.e[:end], result.d[:end], FS, f_m, (1, 2, 3), 0.5)


@pytest.mark.parametrize('method', ['fxlms-true-s', 'modified'])
def test_gearbox_attenuation_and_speed_step(method: str) -> None:
    r = _step_run(method)
    assert not r.diverged
    assert np.all(np.isfinite(r.e)) and np.all(np.isfinite(r.w_norm))
    assert np.all(np.isfinite(r.u)) and np.max(np.abs(r.u)) < 200.0  # never at the force limit
    step = int(STEP_S * FS)
    before = _attenuation(r, 500.0, step)
    after = _attenuation(r, 1000.0, len(r.e))
    msg = f'{method}: dB at (f_m, 2f_m, 3f_m) x (s3, s4): 500 rpm {before.round(1).tolist()}, ' \
          f'1000 rpm {after.round(1).tolist()}'
    assert np.all(before >= REQUIRED[:, None]), msg
    assert np.all(after >= REQUIRED[:, None]), msg
    # the controlled broadband level never exceeds the uncontrolled one by more than 10 %
    assert np.std(r.e[-5000:]) < 1.1 * np.std(r.d[-5000:]), msg


def test_gearbox_control_is_what_attenuates() -> None:
    """The same run with mu_w = 0 attenuates nothing (the test can fail)."""
    cfg = gearbox_three_orders_config(method='fxlms-true-s', duration_s=0.6, mu_w=0.0)
    r = run(cfg, progress=False)
    att = spectra.attenuation_db(r.e, r.d, FS, 28 * 500 / 60, (1, 2, 3), 0.5)
    assert np.all(np.abs(att) < 0.01)


# ---------------------------------------------------------------------------------- spectra
def _tones(n: int, fs: float, f0: float, amps: dict[int, tuple[float, float]],
           noise: float = 0.0, seed: int = 1) -> np.ndarray:
    t = np.arange(n) / fs
    x = np.zeros(n)
    for h, (a, phase) in amps.items():
        x += a * np.cos(2 * np.pi * h * f0 * t + phase)
    if noise:
        x += noise * np.random.default_rng(seed).standard_normal(n)
    return x


def test_line_amplitude_exact_bin() -> None:
    fs, f0 = 10_000.0, 233.33333333333334
    amps = {1: (0.3, 0.1), 2: (1.5, -1.0), 3: (0.02, 2.0), 12: (5.0, 0.0)}
    x = _tones(9600, fs, f0, amps)  # 224 periods: every n f0 on an FFT bin
    got = spectra.line_amplitude(x, [f0, 2 * f0, 3 * f0, 12 * f0], fs)
    np.testing.assert_allclose(got, [0.3, 1.5, 0.02, 5.0], rtol=1e-9, atol=1e-12)
    freqs, spec = spectra.amplitude_spectrum(x, fs)
    k = int(np.argmin(np.abs(freqs - 2 * f0)))
    assert abs(spec[k] - 1.5) < 1e-9


def test_line_amplitude_off_bin_and_multichannel() -> None:
    fs, f0 = 10_000.0, 251.7
    x = np.stack([_tones(5000, fs, f0, {1: (1.0, 0.3), 2: (0.5, 0.0)}),
                  _tones(5000, fs, f0, {1: (0.1, 1.0), 3: (0.25, 0.0)})], axis=1)
    got = spectra.line_amplitude(x, [f0, 2 * f0, 3 * f0], fs)
    np.testing.assert_allclose(got, [[1.0, 0.1], [0.5, 0.0], [0.0, 0.25]], atol=2e-3)


def test_steady_segment_whole_periods() -> None:
    seg = spectra.steady_segment(20_000, 10_000.0, 233.33333333333334, 0.5)
    n = seg.stop - seg.start
    assert seg.stop == 20_000 and n == 4800  # 112 mesh periods at 500 rpm
    seg = spectra.steady_segment(20_000, 10_000.0, 466.6666666666667, 0.5)
    assert (seg.stop - seg.start) * 466.6666666666667 / 10_000.0 == pytest.approx(
        round((seg.stop - seg.start) * 466.6666666666667 / 10_000.0), abs=1e-9)


def test_attenuation_known_ratios_and_noise_floor() -> None:
    fs, f0 = 10_000.0, 233.33333333333334
    d = np.stack([_tones(20_000, fs, f0, {1: (0.01, 0.0), 2: (0.1, 1.0), 3: (0.03, 2.0)})] * 2,
                 axis=1)
    e = np.stack([_tones(20_000, fs, f0, {1: (0.001, 0.5), 2: (0.001, 0.0), 3: (0.03, 2.0)}),
                  _tones(20_000, fs, f0, {1: (0.01, 0.0), 2: (0.0001, 0.0), 3: (0.003, 0.0)})],
                 axis=1)
    att = spectra.attenuation_db(e, d, fs, f0)
    np.testing.assert_allclose(att, [[20.0, 0.0], [40.0, 60.0], [0.0, 20.0]], atol=1e-6)
    rows = spectra.harmonic_table(e + _tones(20_000, fs, f0, {}, noise=0.002)[:, None], d, fs, f0)
    floor = rows[0][0].e_floor
    # Hann bin of white noise: median ~ 2.0 sigma / sqrt(n), n = 4800
    assert 0.5 * 2.0 * 0.002 / np.sqrt(4800) < floor < 2.0 * 2.0 * 0.002 / np.sqrt(4800)
    # a line cancelled below the floor counts as attenuated to the floor, not further
    # (noise with its bins k-1..k+1 at f0 removed over the analysed segment: its Hann amplitude
    # at f0 is then 0, as after a narrow-band canceller, while the floor stays)
    noise = _tones(20_000, fs, f0, {}, noise=0.002)
    seg = spectra.steady_segment(20_000, fs, f0, 0.5)
    spec = np.fft.rfft(noise[seg])
    k0 = round(f0 * (seg.stop - seg.start) / fs)
    spec[k0 - 1:k0 + 2] = 0.0
    noise[seg] = np.fft.irfft(spec, seg.stop - seg.start)
    quiet = spectra.harmonic_table(noise[:, None], d[:, :1], fs, f0)[0][0]
    assert quiet.floor_limited and not rows[1][1].floor_limited
    assert quiet.attenuation_db == pytest.approx(20 * np.log10(0.01 / quiet.e_floor))
    assert quiet.raw_attenuation_db > quiet.attenuation_db + 10
    with pytest.raises(ValueError):
        spectra.attenuation_db(e[:, :1], d, fs, f0)


def test_convergence_time() -> None:
    times = np.array([0.1, 0.2, 0.3, 0.4])
    att = np.zeros((4, 3, 2))
    att[:, :, :] = [[[5]], [[25]], [[35]], [[40]]]
    assert spectra.convergence_time(times, att, [20, 30, 20]) == pytest.approx(0.3)
    assert spectra.convergence_time(times, att, [50, 50, 50]) is None
