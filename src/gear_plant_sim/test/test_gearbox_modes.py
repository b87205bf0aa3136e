"""Modal checks of the gearbox model: EXPECTED_RESULTS.md B1–B6."""

from __future__ import annotations

import numpy as np
import pytest

from gear_plant_sim.gearbox import GearboxParams, build_core, fe
from gear_plant_sim.gearbox import linear as lin

P = GearboxParams()


@pytest.fixture(scope='module')
def core():
    return build_core(P, 10000.0, 4, 16)


@pytest.fixture(scope='module')
def system_modes(core):
    return fe.system_modes(core.fm)


def test_b1_pinned_shaft_frequencies() -> None:
    """B1 [I]: shaft alone, one plane, pinned at the bearings, gear m_g and I_d (±0.5 %)."""
    expected = [644.5, 2640.7, 4743.8, 6539.2, 8656.9, 11287.3]  # EXPECTED_RESULTS.md B1
    f = fe.pinned_shaft_frequencies(P, 6)
    np.testing.assert_allclose(f, expected, rtol=5e-3)


def test_b2_against_paper_table3() -> None:
    """B2 [P]: every mode within ±10 % of paper Table 3; rms log error 6.4 %."""
    table3 = np.array([602.01, 2916.8, 4461.6, 6561.9, 8601.4, 12222.4])  # EXPECTED_RESULTS B2
    f = fe.pinned_shaft_frequencies(P, 6)
    assert np.all(np.abs(f / table3 - 1) <= 0.10)
    rms_log = np.sqrt(np.mean(np.log(f / table3) ** 2))
    assert rms_log == pytest.approx(0.064, abs=0.005)


def test_b3_system_modes(system_modes) -> None:
    """B3 [I]: assembled system, mean mesh stiffness: 470.8, 569.4 ×2, 649.3, 831.6,
    1462.7–1473.2 ×4 Hz (±0.5 %)."""
    f, _ = system_modes
    expected = [470.8, 569.4, 569.4, 649.3, 831.6]  # EXPECTED_RESULTS.md B3
    np.testing.assert_allclose(f[:5], expected, rtol=5e-3)
    assert np.all(f[5:9] >= 1462.7 * 0.995)
    assert np.all(f[5:9] <= 1473.2 * 1.005)
    assert f[9] > 1473.2 * 1.005


def test_b4_mesh_dominated_modes(core, system_modes) -> None:
    """B4 [I]: mesh-dominated modes 6.02 kHz (70 % strain energy in the mesh), 4.29 kHz (25 %)
    (±1 %)."""
    f, Phi = system_modes
    share = fe.mesh_energy_share(core.fm, Phi)
    top = np.argsort(-share)[:2]
    assert f[top[0]] == pytest.approx(6020.0, rel=0.01)  # EXPECTED_RESULTS.md B4
    assert share[top[0]] == pytest.approx(0.70, abs=0.01)
    assert f[top[1]] == pytest.approx(4290.0, rel=0.01)
    assert share[top[1]] == pytest.approx(0.25, abs=0.01)


def test_b5_first_mode_near_paper_peak(system_modes) -> None:
    """B5 [P]: first system mode within ±3 % of the paper's 476.8 Hz peak."""
    f, _ = system_modes
    assert abs(f[0] / 476.8 - 1) <= 0.03


def test_ritz_basis_size(core) -> None:
    """SPEC §7: 42 modes below 20 kHz + 4 static corrections = 46 vectors, highest 46.9 kHz."""
    assert core.rm.r == 46
    assert core.rm.f_ritz[-1] == pytest.approx(46.9e3, rel=5e-3)


def test_b6_modal_truncation(core) -> None:
    """B6 [I]: act1 → s3 acceleration FRF, reduced vs full, 50–5000 Hz (no lag, no AA):
    max rel. error 4.95e-3 (< 1 %)."""
    f = np.linspace(50.0, 5000.0, 991)
    full = lin.accel_frf_full(core.fm, f)
    red = lin.accel_frf_reduced(core.rm, f)
    err = np.max(np.abs(red - full) / np.abs(full))
    assert err < 0.01
    assert err == pytest.approx(4.95e-3, rel=0.1)  # EXPECTED_RESULTS.md B6 (reference value)
