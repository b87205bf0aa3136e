"""GearboxPlant as a ``gear_plant_sim.plant_core.Plant``: shapes, references, operating
commands, saturation, the disturbance twin, build time, and no ROS dependency."""

from __future__ import annotations

import dataclasses
import pathlib
import time

import numpy as np
import pytest

from gear_plant_sim.gearbox import GearboxParams, GearboxPlant, build_core, checks
from gear_plant_sim.plant_core import Plant, PlantFrame

PKG = pathlib.Path(__file__).resolve().parents[1] / 'gear_plant_sim' / 'gearbox'


def test_protocol_and_shapes() -> None:
    plant = GearboxPlant(harmonics=(1, 2, 3, 4))
    assert isinstance(plant, Plant)
    assert (plant.num_references, plant.num_actuators, plant.num_errors) == (8, 2, 2)
    assert plant.fs == 10000.0 and plant.sample_index == 0
    r = plant.reference(37)
    assert r.shape == (37, 8)
    fr = plant.step(np.zeros((37, 2)))
    assert isinstance(fr, PlantFrame)
    assert fr.error.shape == (37, 2) and fr.disturbance is None
    assert plant.sample_index == 37
    np.testing.assert_array_equal(fr.error, fr.extras['sensors'][:, 2:4])
    for key, cols in (
        ('sensors', 4),
        ('housing_disp', 4),
        ('mesh_force', 1),
        ('contact', 1),
        ('ring_disp', 4),
        ('gear_disp', 4),
        ('actuator_force', 2),
    ):
        assert fr.extras[key].shape == (37, cols), key


def test_tacho_reference_is_mesh_phase() -> None:
    """'tacho': cos/sin of 2π h ψ at the frame's sample instants, ψ = f_m t (ψ0 = 0)."""
    plant = GearboxPlant(harmonics=(1, 2))
    plant.step(np.zeros((13, 2)))
    r = plant.reference(50)
    t = (13 + np.arange(50)) / plant.fs
    for j, h in enumerate((1, 2)):
        np.testing.assert_allclose(
            r[:, 2 * j], np.cos(2 * np.pi * h * plant.mesh_frequency * t), atol=1e-9
        )
        np.testing.assert_allclose(
            r[:, 2 * j + 1], np.sin(2 * np.pi * h * plant.mesh_frequency * t), atol=1e-9
        )


def test_tacho_reference_gains() -> None:
    """'inverse-s': a_h = 1/σ_max(S(h f_m)) of the error paths, re-evaluated at set_speed;
    a tuple gives fixed amplitudes; unknown kinds are refused."""
    plant = GearboxPlant(harmonics=(1, 2, 3), reference_gain='inverse-s')
    S = plant.secondary_path(1024)  # FIR S, long enough for its DTFT to match the model FRF
    for rpm in (500.0, 1000.0):
        plant.set_speed(rpm)
        want = []
        for h in (1, 2, 3):
            z = np.exp(-2j * np.pi * h * plant.mesh_frequency / plant.fs * np.arange(1024))
            want.append(1.0 / np.linalg.svd(S @ z, compute_uv=False)[0])
        np.testing.assert_allclose(plant.reference_gains, want, rtol=1e-3)
        r = plant.reference(40)
        amp = np.hypot(r[:, 0::2], r[:, 1::2])
        np.testing.assert_allclose(amp, np.broadcast_to(plant.reference_gains, amp.shape),
                                   rtol=1e-9)
    assert plant.reference_gains[0] == pytest.approx(10.7, rel=0.02)  # 466.7 Hz at 1000 rpm
    fixed = GearboxPlant(harmonics=(1, 2), reference_gain=(2.0, 0.5))
    r = fixed.reference(30)
    np.testing.assert_allclose(np.hypot(r[:, 0], r[:, 1]), 2.0, rtol=1e-12)
    np.testing.assert_allclose(np.hypot(r[:, 2], r[:, 3]), 0.5, rtol=1e-12)
    np.testing.assert_array_equal(GearboxPlant(harmonics=(1,)).reference_gains, [1.0])
    with pytest.raises(ValueError):
        GearboxPlant(reference_gain='bogus')
    with pytest.raises(ValueError):
        GearboxPlant(harmonics=(1, 2), reference_gain=(1.0,))


def test_set_speed_keeps_phase_continuous() -> None:
    plant = GearboxPlant(harmonics=(1,))
    plant.step(np.zeros((100, 2)))
    psi_end = plant.step(np.zeros((1, 2))).extras['mesh_phase'][0, 0]
    plant.set_speed(1000.0)
    assert plant.mesh_frequency == pytest.approx(466.6667, rel=1e-6)
    fr = plant.step(np.zeros((10, 2)))
    psi = fr.extras['mesh_phase'][:, 0]
    f_old, f_new = 233.3333333, 466.6666667
    assert psi[0] == pytest.approx((psi_end + f_old / plant.fs) % 1.0, abs=1e-9)
    np.testing.assert_allclose(np.diff(psi), f_new / plant.fs, atol=1e-9)
    with pytest.raises(ValueError):
        GearboxPlant(rpm=20000.0, R=1)


def test_accel_reference_is_delayed_s1_s2() -> None:
    plant = GearboxPlant(reference='accel')
    assert plant.num_references == 2
    assert np.all(plant.reference(20) == 0.0)
    fr = plant.step(np.zeros((20, 2)))
    np.testing.assert_array_equal(plant.reference(20), fr.extras['sensors'][:, 0:2])
    fixed = GearboxPlant(reference='accel', reference_delay=30)
    s = checks.run(fixed, 40, 20)['sensors']
    np.testing.assert_array_equal(fixed.reference(20), s[10:30, 0:2])
    with pytest.raises(ValueError):
        fixed.reference(31)


def test_saturation_and_current() -> None:
    p = GearboxParams()
    a, b = GearboxPlant(), GearboxPlant()
    fa = a.step(np.full((50, 2), 1000.0))
    fb = b.step(np.full((50, 2), p.u_max))
    np.testing.assert_array_equal(fa.error, fb.error)
    np.testing.assert_allclose(fa.extras['current'], p.u_max / p.current_gain)
    # first-order lag: F_a(t) = u_max (1 − exp(−t/τ_a)) at the sample instants
    t = np.arange(50) / a.fs
    np.testing.assert_allclose(
        fa.extras['actuator_force'][:, 0],
        p.u_max * (1 - np.exp(-t / p.tau_a)),
        rtol=1e-9,
        atol=1e-9,
    )


def test_lag_switch() -> None:
    plant = GearboxPlant(params=dataclasses.replace(GearboxParams(), actuator_lag=False))
    assert plant.bank.nz == 112
    fr = plant.step(np.full((10, 2), 5.0))
    np.testing.assert_array_equal(fr.extras['actuator_force'], 5.0)


def test_disturbance_twin() -> None:
    """track_disturbance: PlantFrame.disturbance = the error of the same run with u = 0."""
    u = np.column_stack([np.sin(np.arange(300) * 0.3), np.cos(np.arange(300) * 0.2)]) * 10
    twin = GearboxPlant(track_disturbance=True, noise_std=0.002, seed=5)
    free = GearboxPlant(noise_std=0.002, seed=5)
    out_t = checks.run(twin, 300, 60, u)
    out_f = checks.run(free, 300, 60)
    np.testing.assert_array_equal(out_t['disturbance'], out_f['error'])
    assert np.abs(out_t['error'] - out_t['disturbance']).max() > 1e-3


def test_reset_reproduces_and_noise_is_seeded() -> None:
    plant = GearboxPlant(noise_std=0.002, seed=11)
    a = plant.step(np.zeros((200, 2))).error
    plant.reset()
    b = plant.step(np.zeros((200, 2))).error
    np.testing.assert_array_equal(a, b)
    c = GearboxPlant(noise_std=0.002, seed=12).step(np.zeros((200, 2))).error
    assert not np.array_equal(a, c)


def test_set_load_changes_mesh_force() -> None:
    plant = GearboxPlant()
    plant.set_load(10.0)
    out = checks.run(plant, 3000, 500)
    F = out['mesh_force'][-2000:, 0]
    assert F.mean() == pytest.approx(10.0 / GearboxParams().r_b, rel=0.02)


def test_set_load_mid_run_fast_path_consistent() -> None:
    """A load change mid-run gives the same result on the fast and the per-sub-step path (the
    cached sample products are rebuilt), and reset restores the constructor's load."""
    runs = []
    for sp in (True, False):
        plant = GearboxPlant(sample_products=sp)
        a = checks.run(plant, 500, 100)
        plant.set_load(8.0)
        b = checks.run(plant, 1500, 100)
        runs.append(np.vstack([a['mesh_force'], b['mesh_force']]))
        plant.reset()
        assert plant.load == GearboxParams().T_l
    np.testing.assert_allclose(runs[0], runs[1], rtol=0, atol=1e-9 * np.abs(runs[1]).max())
    assert runs[0][-500:].mean() == pytest.approx(8.0 / GearboxParams().r_b, rel=0.02)


def test_static_start_is_equilibrium_in_front_contact() -> None:
    plant = GearboxPlant()
    p = plant.params
    lam0 = plant.step(np.zeros((1, 2))).extras['mesh_deflection'][0, 0]
    assert lam0 == pytest.approx(p.delta + p.static_deflection, rel=1e-3)


def test_build_time_below_one_second() -> None:
    """Model build (full model, eigenproblems, 80 exponentials, 185 products) < 1 s of CPU time
    (CPU rather than wall time: the test machine is shared)."""
    t0 = time.process_time()
    core = build_core.__wrapped__(GearboxParams(), 10000.0, 4, 16)
    GearboxPlant()
    assert time.process_time() - t0 < 1.0
    assert len(core.aug) == 185


def test_no_ros_import_in_plant_core() -> None:
    for path in PKG.glob('*.py'):
        text = path.read_text()
        assert 'import rclpy' not in text and 'from rclpy' not in text, path
