"""Steady run at 500 rpm without control: EXPECTED_RESULTS.md C1–C10.

One 1.0 s run from the static equilibrium (u = 0) is shared by the module; spectra use the last
0.96 s (9600 samples, Hann window, amplitude 2|X|/Σw), so every mesh harmonic falls on a bin.
"""

from __future__ import annotations

import numpy as np
import pytest

from gear_plant_sim.gearbox import checks

FS = 10000.0
N_LAST = 9600


@pytest.fixture(scope='module')
def steady():
    plant, out = checks.steady_run(seconds=1.0)
    tail = {k: v[-N_LAST:] for k, v in out.items()}
    return plant, out, tail


def lines(x: np.ndarray, f_m: float, harmonics) -> np.ndarray:
    return checks.harmonic_amplitudes(x, FS, f_m, harmonics)


def test_c1_no_separation_no_back_contact(steady) -> None:
    """C1 [I]: teeth never separate, no back-flank contact: 0 % / 0 % of samples (exact)."""
    _, out, _ = steady
    assert np.all(out['contact'] == 1)
    assert out['contact_starts'].sum() == 0


def test_c2_mesh_force(steady) -> None:
    """C2 [I]: mesh force mean / min / max 119.87 / 61.78 / 209.45 N (±1 % / ±3 N / ±3 N)."""
    _, _, tail = steady
    F = tail['mesh_force'][:, 0]
    assert F.mean() == pytest.approx(119.87, rel=0.01)  # EXPECTED_RESULTS.md C2
    assert F.min() == pytest.approx(61.78, abs=3.0)
    assert F.max() == pytest.approx(209.45, abs=3.0)


def test_c3_c4_error_sensor_displacement_2x_dominant(steady) -> None:
    """C3 [P]: largest displacement line at s3/s4 at 2 f_m exactly, 8.64 / 8.79 nm (±10 %);
    C4 [P]: 2× line ÷ next-largest line ≥ 1.5 (2.10 s3, 2.57 s4)."""
    plant, _, tail = steady
    for j, expected in enumerate((8.64e-9, 8.79e-9)):  # EXPECTED_RESULTS.md C3
        # lines = local spectral peaks above 10 Hz (the static deflection is not a line)
        top = checks.top_lines(tail['housing_disp'][:, 2 + j], FS, 2)
        assert abs(top[0][0] - 2 * plant.mesh_frequency) < 1e-6
        assert top[0][1] == pytest.approx(expected, rel=0.10)
        assert top[0][1] / top[1][1] >= 1.5  # EXPECTED_RESULTS.md C4


def test_c5_driving_shaft_housings(steady) -> None:
    """C5 [I]: S1R, S1B housing displacement 2× line 24.1 / 24.6 nm (±10 %), next line < 4 nm."""
    plant, _, tail = steady
    for j, expected in enumerate((24.1e-9, 24.6e-9)):  # EXPECTED_RESULTS.md C5
        top = checks.top_lines(tail['housing_disp'][:, j], FS, 2)
        assert top[0][0] == pytest.approx(2 * plant.mesh_frequency, abs=0.01)
        assert top[0][1] == pytest.approx(expected, rel=0.10)
        assert top[1][1] < 4e-9


def test_c6_error_sensor_displacement_harmonics(steady) -> None:
    """C6 [I]: s3 housing displacement lines 1×…12× [nm] (±15 % each, ±0.05 nm floor)."""
    plant, _, tail = steady
    expected = np.array(
        [0.407, 8.641, 1.384, 0.670, 0.259, 0.288, 4.118, 1.630, 1.248, 1.261, 0.173, 3.642]
    )  # EXPECTED_RESULTS.md C6
    a = lines(tail['housing_disp'][:, 2], plant.mesh_frequency, range(1, 13))[:, 0] * 1e9
    tol = np.maximum(0.15 * expected, 0.05)
    assert np.all(np.abs(a - expected) <= tol), np.round(a, 3)


def test_c7_error_sensor_acceleration_harmonics(steady) -> None:
    """C7 [I]: s3 acceleration lines at 2×, 7×, 12×: 0.0743, 0.434, 1.096 m/s² (±15 %)."""
    plant, _, tail = steady
    a = lines(tail['sensors'][:, 2], plant.mesh_frequency, (2, 7, 12))[:, 0]
    np.testing.assert_allclose(a, [0.0743, 0.434, 1.096], rtol=0.15)  # EXPECTED_RESULTS C7


def test_c8_acceleration_rms(steady) -> None:
    """C8 [I]: acceleration rms s1..s4 = 1.027 / 0.940 / 1.012 / 0.887 m/s² (±10 %)."""
    _, _, tail = steady
    rms = np.sqrt(np.mean(tail['sensors'] ** 2, axis=0))
    np.testing.assert_allclose(rms, [1.027, 0.940, 1.012, 0.887], rtol=0.10)  # EXPECTED C8


def test_c9_largest_acceleration_line_12x(steady) -> None:
    """C9 [P]: the largest acceleration line at every sensor is 12 f_m = 2800 Hz (exact bin)."""
    plant, _, tail = steady
    _, A = checks.amplitude_spectrum(tail['sensors'], FS)
    bin12 = checks.harmonic_bins(plant.mesh_frequency, N_LAST, FS, [12])[0]
    assert np.all(np.argmax(A[1:], axis=0) + 1 == bin12)


def test_c10_all_lines_at_mesh_harmonics(steady) -> None:
    """C10 [P]: the top-10 peaks of s1–s4 all sit at n·f_m (exact bins): periodic steady state."""
    plant, _, tail = steady
    f_m = plant.mesh_frequency
    df = FS / N_LAST
    for j in range(4):
        for f, _ in checks.top_lines(tail['sensors'][:, j], FS, 10):
            n = round(f / f_m)
            assert n >= 1
            assert abs(f - n * f_m) < 0.5 * df, (j, f)
