"""Derived constants of the gearbox plant: EXPECTED_RESULTS.md A1–A9 (±0.1 %)."""

from __future__ import annotations

import pytest

from gear_plant_sim.gearbox import GearboxParams

P = GearboxParams()
TOL = 1e-3  # EXPECTED_RESULTS.md A: ±0.1 % unless noted

CASES = [
    # (id, measured, expected as printed in EXPECTED_RESULTS.md)
    ('A1 r_b [m]', P.r_b, '41.769e-3'),
    ('A1 p_b [m]', P.p_b, '9.3730e-3'),
    ('A1 length of action [m]', P.Z_alpha, '15.353e-3'),
    ('A2 contact ratio', P.eps, '1.6380'),
    ('A2 double-pair fraction', P.double_fraction, '0.6380'),
    ('A3 f_m 500 rpm', P.mesh_frequency(500.0), '233.333'),
    ('A3 f_m 1000 rpm', P.mesh_frequency(1000.0), '466.667'),
    ('A3 f_m 5000 rpm', P.mesh_frequency(5000.0), '2333.33'),
    ('A4 k_s', P.k_s, '8.890e7'),
    ('A4 k_mean', P.k_mean, '1.3145e8'),
    ('A4 k_d', P.k_d, '1.5564e8'),
    ('A5 m_g', P.m_g, '0.27179'),
    ('A5 I_p,g', P.I_pg, '3.0115e-4'),
    ('A5 I per gear', P.I_gear, '5.0393e-4'),
    ('A5 m_e', P.m_e, '0.14443'),
    ('A5 c_m', P.c_m, '435.7'),
    ('A6 static mesh force', P.F_static, '119.71'),
    ('A6 static mesh deflection', P.static_deflection, '0.911e-6'),
    ('A7 k_A', P.k_A, '7.601e7'),
    ('A7 k_eq', P.k_eq, '5.042e6'),
    ('A7 current gain', P.current_gain, '30.3'),
    ('A8 shaft mass', P.shaft_mass, '1.8821'),
    ('A8 shaft polar inertia', P.I_p_shaft, '2.0278e-4'),
    ('A9 first-contact time', P.first_contact_time, '0.926e-3'),
]


def half_unit(printed: str) -> float:
    """Half a unit in the last printed digit of a value like '30.3' or '8.890e7'."""
    mant, _, exp = printed.lower().partition('e')
    decimals = len(mant.split('.')[1]) if '.' in mant else 0
    return 0.5 * 10.0 ** (int(exp or 0) - decimals)


@pytest.mark.parametrize(('name', 'measured', 'printed'), CASES, ids=[c[0] for c in CASES])
def test_derived_constant(name: str, measured: float, printed: str) -> None:
    """EXPECTED_RESULTS.md A1–A9: within ±0.1 %, or within the rounding of the printed value
    (A7 prints the current gain 30.25 N/A as 30.3)."""
    expected = float(printed)
    tol = max(TOL * abs(expected), half_unit(printed))
    assert abs(measured - expected) <= tol, f'{name}: {measured} vs {printed}'
