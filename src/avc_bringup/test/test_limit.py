"""Tests of the attenuation limit (avc_bringup.limit); ~5 s (one full and a few linear-only runs).

Measured at seed 0 (bench/gearbox_limit.py), 500 rpm, 0.45 fs (the earlier default cut-off;
0.48 fs now): linear limit 17.97 / 19.86 dB (s3 / s4), linear LS forces open loop 7.59 / 8.27
dB, harmonic-balance fixed point 18.88 / 20.71 dB after 7 updates, largest force 45.9 N at
13 f_m; with the 5 kHz cut-off 21.01 / 22.71 dB (21 orders).
"""

import json
import math

import numpy as np
import pytest

from avc_bringup import limit
from gear_plant_sim.gearbox import GearboxParams

FS = 10_000.0


@pytest.fixture(scope='module')
def at_500():
    return limit.harmonic_limit(500.0)


def test_orders_below_the_cutoff(at_500):
    f_m = GearboxParams().mesh_frequency(500.0)
    cut = limit.DEFAULT_CUTOFF_FRACTION * FS  # 0.48 fs, the controller's
    assert at_500.orders == tuple(range(1, math.floor(cut / f_m) + 1))  # 20 orders
    assert at_500.cutoff_hz == pytest.approx(cut)
    full = limit.harmonic_limit(500.0, cutoff_hz=FS / 2, simulate=False)
    assert len(full.orders) == 21 and full.orders[-1] * f_m < FS / 2


def test_limit_is_sane_at_500_rpm(at_500):
    r = at_500
    assert all(15.0 < x < 30.0 for x in r.limit_db)
    assert min(r.limit_db) < r.limit_db_overall < max(r.limit_db)
    # the orders 1-3 carry a fraction of a percent of the power (the big line is 13 f_m)
    assert all(0.0 <= x < 1.0 for x in r.limit_first3_db)
    assert all(0.95 < x < 1.0 for x in r.harmonic_power_fraction)
    # the residual is well above the sensor noise (mesh content above the cut-off / aliased)
    assert r.noise_limit_db > r.limit_db_overall + 20.0
    assert all(x > 10 * r.noise_std for x in r.residual_rms)


def test_forces_below_the_actuator_limit(at_500):
    u_max = GearboxParams().u_max
    assert 0.0 < at_500.max_force_n < u_max
    assert at_500.max_force_n == pytest.approx(max(max(f) for f in at_500.forces_n))
    assert at_500.max_force_order == 13
    assert not at_500.saturated and max(at_500.peak_force_n) < u_max
    assert len(at_500.forces_n) == len(at_500.line_amplitudes) == len(at_500.orders)


def test_simulated_open_loop(at_500):
    r = at_500
    ol, cv = r.open_loop, r.converged
    assert r.simulated_limit_db == ol.limit_db and r.converged_limit_db == cv.limit_db
    # the mesh couples the orders (linear time-periodic plant): the per-harmonic LS forces as they
    # are fall far short of the linear limit (measured 7.6 / 8.3 dB vs 18.0 / 19.9 dB) ...
    assert all(3.0 < s < lim - 5.0 for s, lim in zip(ol.limit_db, r.limit_db, strict=True))
    # ... the harmonic-balance fixed point cancels every line and comes within ~1 dB of it
    # (measured +0.91 / +0.85 dB: the coupling also lowers the orders above the cut-off)
    assert cv.converged and cv.iterations <= 15
    assert all(abs(c - lim) < 2.0 for c, lim in zip(cv.limit_db, r.limit_db, strict=True))
    assert cv.residual_line_max < 1e-3 * max(max(a) for a in r.line_amplitudes) * 1.1
    assert not cv.saturated and cv.max_force_n < GearboxParams().u_max
    assert ol.contact_loss_fraction == cv.contact_loss_fraction == 0.0


def test_phase_reference_single_order():
    """One well-conditioned order alone (7 f_m, cond(S) 2.1): the linear LS force removes that
    line on the simulated plant (measured: 4.5e-4 of 0.43 m/s^2 left); a wrong phase reference
    or a missing one-sample delay would leave it."""
    r = limit.harmonic_limit(500.0, orders=(7,), iterations=0)
    assert r.converged is None and r.orders == (7,)
    assert r.open_loop.residual_line_max < 0.01 * max(r.line_amplitudes[0])
    np.testing.assert_allclose(r.open_loop.limit_db, r.limit_db, atol=0.05)


def test_ill_conditioned_order(at_500):
    """The largest force is at 13 f_m, where S is nearly singular (both actuators drive one mode
    alike), not at the largest line (12 f_m)."""
    amps = np.array(at_500.line_amplitudes)
    assert int(np.argmax(amps.max(axis=1))) + 1 == 12
    cond = at_500.path_condition
    assert cond[12] == max(cond) and cond[12] > 100.0


def test_line_fit_matches_hann_amplitudes(at_500):
    """The Hann line amplitudes (spectra convention) account for the power of the fitted lines:
    on a whole number of mesh periods both are the exact line amplitudes (up to the noise)."""
    amps = np.array(at_500.line_amplitudes)
    line_power = np.sum(amps**2 / 2.0, axis=0) / np.square(at_500.disturbance_rms)
    np.testing.assert_allclose(line_power, at_500.harmonic_power_fraction, rtol=0.01)


def test_cached_and_json(at_500):
    again = limit.harmonic_limit(500, cutoff_hz=limit.DEFAULT_CUTOFF_FRACTION * FS)
    assert again is at_500
    out = json.loads(json.dumps(at_500.as_dict(), allow_nan=False))
    assert out['orders'][0] == 1 and len(out['limit_db']) == 2
    assert out['simulated_limit_db'] == list(at_500.open_loop.limit_db)
    assert out['converged']['iterations'] == at_500.converged.iterations


@pytest.mark.parametrize(
    ('kwargs', 'message'),
    [
        ({'rpm': 0.0}, 'rpm must be a positive number'),
        ({'rpm': -500.0}, 'rpm must be a positive number'),
        ({'rpm': math.nan}, 'rpm must be a positive number'),
        ({'rpm': 500.0, 'cutoff_hz': 6000.0}, r'cutoff_hz must be in \(0, fs/2'),
        ({'rpm': 500.0, 'cutoff_hz': 0.0}, r'cutoff_hz must be in \(0, fs/2'),
        ({'rpm': 500.0, 'cutoff_hz': 200.0}, 'not above the mesh frequency'),
        ({'rpm': 500.0, 'orders': (1, 2), 'cutoff_hz': 4000.0}, 'not both'),
        ({'rpm': 500.0, 'orders': (0, 1)}, 'distinct positive integers'),
        ({'rpm': 500.0, 'orders': (1, 1)}, 'distinct positive integers'),
        ({'rpm': 500.0, 'orders': (1.5,)}, 'distinct positive integers'),
        ({'rpm': 500.0, 'orders': (22,)}, 'not below Nyquist'),
        ({'rpm': 500.0, 'window_s': 0.0}, 'window_s must be > 0'),
    ],
)
def test_bad_input(kwargs, message):
    with pytest.raises(ValueError, match=message):
        limit.harmonic_limit(**kwargs)
