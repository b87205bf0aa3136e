"""Tests of the FIR benchmark plant (paper Eq. 18)."""

import numpy as np
import pytest
from scipy.signal import lfilter

from gear_plant_sim.fir_benchmark import P_EQ18, S_EQ18, FirBenchmarkConfig, FirBenchmarkPlant
from gear_plant_sim.plant_core import Plant


def run_plant(plant, u, frames):
    xs, es, ds = [], [], []
    start = 0
    for n in frames:
        xs.append(plant.reference(n))
        out = plant.step(u[start:start + n])
        es.append(out.error)
        ds.append(out.disturbance)
        start += n
    return np.concatenate(xs), np.concatenate(es), np.concatenate(ds)


def test_eq18_taps_and_protocol():
    # Paper Eq. 18, taps 0..9 and 0..4.
    assert P_EQ18.tolist() == [0.001, 0.005, -0.005, 0.75, 0.5, -0.35, -0.4, 0.2, 0.4, -0.1]
    assert S_EQ18.tolist() == [0.01, 0.01, 0.9, -0.01, -0.75]
    plant = FirBenchmarkPlant()
    assert isinstance(plant, Plant)
    assert (plant.num_references, plant.num_actuators, plant.num_errors) == (1, 1, 1)


def test_error_is_p_times_x_plus_s_times_u_for_any_partition():
    u = np.random.default_rng(3).standard_normal((1000, 1))
    cfg = FirBenchmarkConfig(ref_noise_std=0.1, meas_noise_std=0.0, seed=5)
    x1, e1, d1 = run_plant(FirBenchmarkPlant(cfg), u, [1] * 1000)
    x7, e7, _ = run_plant(FirBenchmarkPlant(cfg), u, [7] * 142 + [6])
    np.testing.assert_array_equal(x1, x7)
    np.testing.assert_allclose(e1, e7, rtol=0, atol=1e-14)
    ref = lfilter(P_EQ18, 1.0, x1[:, 0]) + lfilter(S_EQ18, 1.0, u[:, 0])
    np.testing.assert_allclose(e1[:, 0], ref, atol=1e-13)
    np.testing.assert_allclose(d1[:, 0], lfilter(P_EQ18, 1.0, x1[:, 0]), atol=1e-13)


def test_reference_is_the_papers_sine():
    plant = FirBenchmarkPlant()
    x = plant.reference(20)
    np.testing.assert_allclose(x[:, 0], np.sin(1000 * np.pi * np.arange(20) * 1e-4), atol=1e-15)


def test_secondary_path_change_inside_a_frame():
    cfg = FirBenchmarkConfig(change_at=5, secondary_after=-S_EQ18.reshape(1, 1, -1))
    plant = FirBenchmarkPlant(cfg)
    u = np.zeros((10, 1))
    u[0] = 1.0
    _, e, d = run_plant(plant, u, [10])
    impulse = (e - d)[:, 0]
    np.testing.assert_allclose(impulse[:5], S_EQ18)  # before the change
    assert np.all(impulse[5:] == 0.0)  # the impulse response ended; S changed at sample 5
    u2 = np.zeros((10, 1))
    u2[0] = 1.0
    _, e2, d2 = run_plant(plant, u2, [10])
    np.testing.assert_allclose((e2 - d2)[:5, 0], -S_EQ18)
    np.testing.assert_allclose(plant.secondary_path(8)[0, 0, :5], -S_EQ18)


def test_injected_signals_and_bad_input():
    x = np.ones((4, 1))
    d = np.full((4, 1), 2.0)
    plant = FirBenchmarkPlant(reference=x, disturbance=d)
    np.testing.assert_array_equal(plant.reference(4), x)
    np.testing.assert_array_equal(plant.step(np.zeros((4, 1))).error, d)
    with pytest.raises(ValueError, match='injected reference has 4 samples'):
        plant.reference(1)
    with pytest.raises(ValueError, match='drive must have shape'):
        FirBenchmarkPlant().step(np.zeros((3, 2)))
    with pytest.raises(ValueError, match='tone_hz must be in'):
        FirBenchmarkPlant(FirBenchmarkConfig(tone_hz=6000.0))


def test_seeded_noise_is_reproducible():
    cfg = FirBenchmarkConfig(ref_noise_std=0.1, meas_noise_std=0.01, seed=9)
    u = np.zeros((50, 1))
    a = run_plant(FirBenchmarkPlant(cfg), u, [50])
    b = run_plant(FirBenchmarkPlant(cfg), u, [10] * 5)
    for left, right in zip(a, b, strict=True):
        np.testing.assert_allclose(left, right, atol=1e-14)
