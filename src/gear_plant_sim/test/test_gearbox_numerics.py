"""Numerics and determinism of the gearbox plant: EXPECTED_RESULTS.md D1–D6, D9.

The convergence checks D2–D4 need R = 32 / n_tau = 64 reference runs and are marked slow (they
also run in bench/gearbox_checks.py).
"""

from __future__ import annotations

import numpy as np
import pytest

from gear_plant_sim.gearbox import GearboxPlant, checks

FS = 10000.0


def _drive(n: int) -> np.ndarray:
    t = np.arange(n) / FS
    return np.column_stack(
        [20.0 * np.sin(2 * np.pi * 466.67 * t), 15.0 * np.cos(2 * np.pi * 311.0 * t + 0.3)]
    )


def _run_frames(frame: int, noise: float) -> dict[str, np.ndarray]:
    plant = GearboxPlant(noise_std=noise, seed=7, track_disturbance=True)
    out = checks.run(plant, 2000, frame, _drive(2000))
    return out


@pytest.mark.parametrize('noise', [0.0, 0.002])
def test_d1_frame_partition_invariance(noise: float) -> None:
    """D1 [I]: 0.2 s of sinusoidal u in frames of 1, 7, 100 and 2000 samples, with and without
    seeded noise: outputs bitwise identical (exact)."""
    runs = {f: _run_frames(f, noise) for f in (1, 7, 100, 2000)}
    ref = runs[2000]
    for f in (1, 7, 100):
        for key, v in ref.items():
            assert np.array_equal(runs[f][key], v), (f, key)
    if noise:
        assert np.std(ref['sensors'] - _run_frames(2000, 0.0)['sensors']) > 0.001


def test_d1_tacho_reference_partition_invariance() -> None:
    """The tacho reference of D1-style runs does not depend on the frame partition either."""
    refs = {}
    for f in (1, 7, 100):
        plant = GearboxPlant()
        parts = []
        for _ in range(700 // f):
            parts.append(plant.reference(f))
            plant.step(np.zeros((f, 2)))
        refs[f] = np.vstack(parts)
    assert np.array_equal(refs[1], refs[7])
    assert np.array_equal(refs[1], refs[100][:700])


@pytest.fixture(scope='module')
def startup():
    plant = GearboxPlant(from_static=False)
    out = checks.run(plant, 3000, 100)
    return out, checks.startup_metrics(out, FS)


def test_d5_startup_impacts(startup) -> None:
    """D5 [I]: start-up from rest: first contact 1.0 ms (±0.1 ms); 10 contact starts (8–12);
    end of separation ≈ 5 ms (≤ 6 ms); peak mesh force 1.08–1.10 kN (±5 %); peak |a_s3|
    153 m/s² (±5 %)."""
    _, m = startup
    assert m['first_contact_ms'] == pytest.approx(1.0, abs=0.1)  # EXPECTED_RESULTS.md D5
    assert 8 <= m['contact_starts'] <= 12
    assert m['end_separation_ms'] <= 6.0
    assert 1080.0 * 0.95 <= m['peak_mesh_force'] <= 1100.0 * 1.05
    assert m['peak_abs_a_s3'] == pytest.approx(153.0, rel=0.05)


def test_d5_first_contact_close_to_analytic(startup) -> None:
    """A9/D5: the first contact falls on the first sample after √(2δ I2/(T_l r_b)) = 0.926 ms."""
    out, _ = startup
    first = int(np.argmax(out['contact'][:, 0] > 0))
    assert first == int(np.ceil(0.926e-3 * FS))


def test_d6_startup_steady_tail(startup) -> None:
    """D6 [I]: start-up steady tail, s3 rms over 0.2–0.3 s = 1.016 m/s² (±2 %)."""
    out, _ = startup
    rms = np.sqrt(np.mean(out['sensors'][2000:3000, 2] ** 2))
    assert rms == pytest.approx(1.016, rel=0.02)  # EXPECTED_RESULTS.md D6


def test_d9_secondary_path_strictly_proper() -> None:
    """D9 [I]: tap 0 of every secondary-path impulse response is exactly 0."""
    plant = GearboxPlant()
    S = plant.secondary_path(256)
    assert S.shape == (2, 2, 256)
    assert np.all(S[:, :, 0] == 0.0)
    assert np.all(np.abs(S[:, :, 1:4]).max(axis=-1) > 0)


def test_d9_simulation_strictly_proper() -> None:
    """y[i] is sampled before u[i] acts: a pulse at sample 50 leaves samples ≤ 50 unchanged."""
    a, b = GearboxPlant(), GearboxPlant()
    u = np.zeros((100, 2))
    u[50, 0] = 100.0
    ya = a.step(np.zeros((100, 2))).extras['sensors']
    yb = b.step(u).extras['sensors']
    assert np.array_equal(ya[:51], yb[:51])
    assert np.abs(yb[51:] - ya[51:]).max() > 0


@pytest.fixture(scope='module')
def converged():
    _, out = checks.steady_run(seconds=0.2, R=32, n_tau=64, frame=2000)
    return out['sensors']


@pytest.mark.slow
@pytest.mark.parametrize(
    ('R', 'n_tau', 'expected'),
    [(1, 16, 3.0e-2), (2, 16, 1.3e-2), (4, 16, 7.6e-3), (8, 16, 3.9e-3), (4, 64, 1.7e-3)],
)
def test_d2_convergence(converged, R: int, n_tau: int, expected: float) -> None:
    """D2 [I]: rel. rms accel error vs R = 32 / n_tau = 64 over 0.2 s: 3.0e-2, 1.3e-2, 7.6e-3,
    3.9e-3, 1.7e-3; R = 4 / n_tau = 16 < 1 %. (The other levels are checked to ±20 %.)"""
    err = checks.convergence_error(R, n_tau, converged)
    if (R, n_tau) == (4, 16):
        assert err < 0.01
    assert err == pytest.approx(expected, rel=0.2)


@pytest.mark.slow
def test_d3_switch_resolution(converged) -> None:
    """D3 [I]: the error depends on 1/(fs R n_tau) only: (1, 64) equals (4, 16) to 3 digits."""
    a = checks.convergence_error(1, 64, converged)
    b = checks.convergence_error(4, 16, converged)
    assert float(f'{a:.3g}') == float(f'{b:.3g}')


@pytest.mark.slow
def test_d4_nearest_boundary_switching(converged) -> None:
    """D4 [I]: n_tau = 1 at R = 4 is much worse: 1.36e-1 (> 5 %)."""
    assert checks.convergence_error(4, 1, converged) > 0.05


@pytest.mark.parametrize('from_static', [True, False])
def test_fast_path_equals_substep_path(from_static: bool) -> None:
    """The per-sample product path equals one mat-vec per sub-step up to rounding, including
    the contact events of the start-up from rest (SPEC §7; gearbox/stepper.py)."""
    u = _drive(1500)
    fast = checks.run(GearboxPlant(from_static=from_static), 1500, 100, u)
    slow = checks.run(GearboxPlant(from_static=from_static, sample_products=False), 1500, 100, u)
    np.testing.assert_array_equal(fast['contact'], slow['contact'])
    for key in ('sensors', 'mesh_force', 'housing_disp'):
        scale = np.abs(slow[key]).max()
        assert np.abs(fast[key] - slow[key]).max() <= 1e-9 * scale, key
