"""Linearised secondary and feedback paths: EXPECTED_RESULTS.md E1–E9, D9 (SPEC §8).

Linearised model: front contact, k = k̄, ZOH at 10 kHz, 2 kHz actuator lag, 4 kHz AA filter.
"""

from __future__ import annotations

import numpy as np
import pytest

from gear_plant_sim.gearbox import GearboxParams, GearboxPlant
from gear_plant_sim.gearbox import linear as lin

FS = 10000.0
P = GearboxParams()
F_M = P.mesh_frequency(500.0)


@pytest.fixture(scope='module')
def plant():
    return GearboxPlant()


@pytest.fixture(scope='module')
def h(plant):
    return lin.impulse_response(plant.core.rm, FS, 4096)


@pytest.fixture(scope='module')
def s_harm(plant):
    """(6, 4, 2) exact discrete FRF at 1..6 f_m (sensors s1..s4, actuators a1, a2)."""
    return lin.frf_discrete(plant.core.rm, FS, F_M * np.arange(1, 7))


def test_e1_error_paths_at_2fm(s_harm) -> None:
    """E1 [I]: |S| at 2 f_m: a1→s3, a1→s4, a2→s3, a2→s4 = 5.03e-2, 4.33e-2, 4.30e-2, 5.16e-2
    m/s²/N (±5 %)."""
    S = s_harm[1]
    got = [abs(S[2, 0]), abs(S[3, 0]), abs(S[2, 1]), abs(S[3, 1])]
    np.testing.assert_allclose(got, [5.03e-2, 4.33e-2, 4.30e-2, 5.16e-2], rtol=0.05)


def test_e2_error_paths_at_1fm(s_harm) -> None:
    """E2 [I]: |S| at 1 f_m: a1→s3, a1→s4 = 5.24e-3, 2.42e-3 (±5 %)."""
    S = s_harm[0]
    np.testing.assert_allclose([abs(S[2, 0]), abs(S[3, 0])], [5.24e-3, 2.42e-3], rtol=0.05)


def test_e3_onset_and_peak_taps(h) -> None:
    """E3 [I]: error paths: first tap above 5 % of the peak = 3 (±1); peak at taps 7–15 (±1)."""
    for k in (2, 3):
        for j in (0, 1):
            x = np.abs(h[k, j])
            assert abs(int(np.argmax(x > 0.05 * x.max())) - 3) <= 1
            assert 6 <= int(np.argmax(x)) <= 16


def test_e4_energy_taps(h) -> None:
    """E4 [I]: taps holding 90 / 99 / 99.9 % of the energy: 35–37 / 76–79 / 123–128 (±5 %)."""
    for k in (2, 3):
        for j in (0, 1):
            n90, n99, n999 = lin.energy_taps(h[k, j], (0.9, 0.99, 0.999))
            assert 35 * 0.95 <= n90 <= 37 * 1.05
            assert 76 * 0.95 <= n99 <= 79 * 1.05
            assert 123 * 0.95 <= n999 <= 128 * 1.05


def test_fir_matches_exact_frf(h, s_harm) -> None:
    """The 4096-tap FIR reproduces the exact discrete FRF (consistency of linear.py)."""
    Sf = lin.frf_fir(h[2:4], F_M * np.arange(1, 7), FS)
    np.testing.assert_allclose(Sf, s_harm[:, 2:4], rtol=1e-8, atol=1e-12)


def _conditions(h: np.ndarray, s_harm: np.ndarray, L: int) -> np.ndarray:
    Sh = lin.frf_fir(h[2:4, :, :L], F_M * np.arange(1, 7), FS)
    return np.array([lin.fxlms_condition(Sh[i], s_harm[i, 2:4]) for i in range(6)])


def test_e5_32_taps_inadequate(h, s_harm) -> None:
    """E5 [P]: 32-tap Ŝ: min Re eig(ŜᴴS)/|eig| at 1…6 f_m = −0.59, +0.22, −0.58, +0.98,
    +0.57, +0.80: fails at 1× and 3× (sign pattern)."""
    c = _conditions(h, s_harm, 32)
    assert list(np.sign(c)) == [-1, 1, -1, 1, 1, 1]


def test_e6_longer_models(h, s_harm) -> None:
    """E6 [P]: L = 64 fails marginally at 2× only (−0.04); L = 128 all ≥ +0.92 (to the
    printed 2 digits); L = 256 all ≈ +1.00."""
    c64 = _conditions(h, s_harm, 64)
    assert list(np.sign(c64)) == [1, -1, 1, 1, 1, 1]
    assert -0.1 < c64[1] < 0
    assert np.all(np.round(_conditions(h, s_harm, 128), 2) >= 0.92)
    assert np.all(_conditions(h, s_harm, 256) > 0.99)


def test_e7_feedback_paths(s_harm) -> None:
    """E7 [P]: actuator → reference sensors s1, s2 at 2 f_m: 9.4e-2–9.7e-2 m/s²/N (±10 %),
    larger than every error path."""
    fb = np.abs(s_harm[1, 0:2, :])
    assert np.all(fb >= 9.4e-2 * 0.9)
    assert np.all(fb <= 9.7e-2 * 1.1)
    assert fb.min() > np.abs(s_harm[1, 2:4, :]).max()


def test_e8_stiffness_variation(plant) -> None:
    """E8 [I]: k_s vs k_d, a1→s3 at 1–4 f_m: largest magnitude change 4.4 % at 3× (±1 %),
    largest phase change 3.8° at 2× (±1°). Magnitude change taken relative to the k̄ path."""
    f = F_M * np.arange(1, 5)
    rm = plant.core.rm
    Ss = lin.frf_discrete(rm, FS, f, k=P.k_s)[:, 2, 0]
    Sd = lin.frf_discrete(rm, FS, f, k=P.k_d)[:, 2, 0]
    Sb = lin.frf_discrete(rm, FS, f)[:, 2, 0]
    dmag = np.abs(np.abs(Sd) - np.abs(Ss)) / np.abs(Sb)
    dphase = np.abs(np.degrees(np.angle(Sd / Ss)))
    assert int(np.argmax(dmag)) == 2
    assert dmag.max() == pytest.approx(0.044, abs=0.01)
    assert int(np.argmax(dphase)) == 1
    assert dphase.max() == pytest.approx(3.8, abs=1.0)


def test_e9_control_force_needed(s_harm) -> None:
    """E9 [P]: disturbance at 2 f_m on s3 (0.0743 m/s², C7) ÷ |S| ≈ 1.5 N ≪ u_max = 200 N."""
    force = 0.0743 / abs(s_harm[1, 2, 0])
    assert 0.5 < force < 5.0
    assert force < P.u_max / 10


def test_secondary_path_interface(plant, h) -> None:
    """Plant.secondary_path(taps) is the (K=2, J=2, taps) error-sensor block of h."""
    S = plant.secondary_path(300)
    assert S.shape == (2, 2, 300)
    np.testing.assert_array_equal(S, h[2:4, :, :300])
