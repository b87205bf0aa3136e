"""Tests of the drive core: summing, limits, slew, non-finite guard, E-stop, ramp, GMA model."""

import numpy as np
import pytest

from actuator_driver.drive import DriveConfig, DriveCore, GmaConfig, GmaModel
from avc_common.config import ConfigError


def test_sum_and_clip():
    core = DriveCore(DriveConfig(force_limit=1.0), 2)
    u = core.drive(np.array([[0.5, 2.0], [-3.0, 0.1]]), np.array([[0.1, 0.0], [0.0, 0.1]]))
    np.testing.assert_allclose(u, [[0.6, 1.0], [-1.0, 0.2]])
    assert core.counters.clipped_samples == 2


def test_defaults_are_exactly_the_clipped_sum():
    """The pipeline and the lock-step graph rely on it (bit-identical runs)."""
    rng = np.random.default_rng(1)
    core = DriveCore(DriveConfig(), 2)
    for _ in range(5):
        y, v = 150 * rng.standard_normal((50, 2)), rng.standard_normal((50, 2))
        np.testing.assert_array_equal(core.drive(y, v), np.clip(y + v, -200.0, 200.0))


@pytest.mark.parametrize('bad', [np.nan, np.inf, -np.inf])
def test_non_finite_frame_never_reaches_the_actuators(bad):
    core = DriveCore(DriveConfig(), 1)
    y = np.array([[1.0], [bad], [2.0]])
    u = core.drive(y, np.zeros((3, 1)))
    assert np.all(u == 0.0)
    assert core.counters.nonfinite_frames == 1


def test_bad_config_and_shape():
    with pytest.raises(ConfigError, match=r"'force_limit' = -1\.0 is outside"):
        DriveCore(DriveConfig(force_limit=-1.0), 1)
    with pytest.raises(ConfigError, match=r"'slew_rate'"):
        DriveCore(DriveConfig(slew_rate=-5.0), 1)
    with pytest.raises(ValueError, match='2 channels'):
        DriveCore(DriveConfig(), 2).drive(np.zeros((3, 1)))


def test_gma_current_gain_matches_the_gearbox_plant():
    from gear_plant_sim.gearbox.params import GearboxParams
    gma = GmaModel()
    assert gma.current_gain == pytest.approx(GearboxParams().current_gain, rel=1e-12)
    assert gma.current_gain == pytest.approx(30.25, abs=0.01)  # SPEC §3.6: 200 N is 6.6 A
    assert gma.current(200.0) == pytest.approx(6.61, abs=0.01)
    assert gma.force(gma.current(12.5)) == pytest.approx(12.5)


def test_current_limit_binds_when_below_the_force_limit():
    core = DriveCore(DriveConfig(current_limit=1.0), 1)
    k_i = core.gma.current_gain
    u = core.drive(np.array([[100.0], [-100.0], [10.0]]))
    np.testing.assert_allclose(u[:, 0], [k_i, -k_i, 10.0])
    np.testing.assert_allclose(core.current(u)[:, 0], [1.0, -1.0, 10.0 / k_i])


def test_slew_rate_limit():
    core = DriveCore(DriveConfig(slew_rate=1000.0), 1, fs=1000.0)  # 1 N per sample
    u = core.drive(np.full((5, 1), 10.0))
    np.testing.assert_allclose(u[:, 0], [1, 2, 3, 4, 5])
    u = core.drive(np.full((3, 1), 5.5))
    np.testing.assert_allclose(u[:, 0], [5.5, 5.5, 5.5])
    assert core.counters.extra['slewed_samples'] == 5


def test_estop_zeroes_at_once_and_latches_until_reset():
    core = DriveCore(DriveConfig(), 1)
    core.drive(np.full((4, 1), 50.0))
    core.emergency_stop()
    for _ in range(3):
        assert np.all(core.drive(np.full((4, 1), 50.0)) == 0.0)
        assert np.all(core.safe_frame(4) == 0.0)
    assert core.state == 'estop'
    core.reset()
    np.testing.assert_array_equal(core.drive(np.full((4, 1), 50.0)), 50.0)


def test_fault_after_undriven_frames_gives_zeros_not_a_ramp_from_the_old_value():
    # the watchdog answers only after its timeout: the bridge has held and then zeroed the
    # actuators meanwhile, so a ramp from the last drive value would be a new step
    core = DriveCore(DriveConfig(ramp_time_s=0.01), 2, fs=1000.0)
    core.drive(np.tile([[100.0, -40.0]], (4, 1)))
    core.set_fault('watchdog')
    assert np.all(core.safe_frame(6, after_gap=True) == 0.0)
    assert np.all(core.drive(np.full((6, 2), 7.0)) == 0.0)  # and stays zero while faulted


def test_disable_and_fault_ramp_to_zero_over_ramp_time():
    core = DriveCore(DriveConfig(ramp_time_s=0.01), 2, fs=1000.0)  # 10 samples
    core.drive(np.tile([[100.0, -40.0]], (4, 1)))
    core.set_fault('watchdog')
    assert not core.output_allowed and core.state == 'fault: watchdog'
    a = core.safe_frame(6)
    b = core.drive(np.full((6, 2), 7.0))  # control while faulted: the ramp goes on
    ramp = np.vstack((a, b))
    np.testing.assert_allclose(ramp[:, 0], 100.0 * np.clip(1 - np.arange(1, 13) / 10, 0, 1))
    np.testing.assert_allclose(ramp[:, 1], -40.0 * np.clip(1 - np.arange(1, 13) / 10, 0, 1))
    assert np.all(core.safe_frame(5) == 0.0)
    core.reset()
    core.set_enabled(False)  # disabled: the same ramp (from the last output, here zero)
    assert np.all(core.drive(np.full((3, 2), 9.0)) == 0.0)
    core.set_enabled(True)
    np.testing.assert_array_equal(core.drive(np.full((3, 2), 9.0)), 9.0)


def test_gma_config_is_validated():
    with pytest.raises(ConfigError, match='gma_turns'):
        GmaModel(GmaConfig(gma_turns=0))
