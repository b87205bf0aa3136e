"""Tests of the drive core: summing, force limit, non-finite guard."""

import numpy as np
import pytest

from actuator_driver.drive import DriveConfig, DriveCore
from avc_common.config import ConfigError


def test_sum_and_clip():
    core = DriveCore(DriveConfig(force_limit=1.0), 2)
    u = core.drive(np.array([[0.5, 2.0], [-3.0, 0.1]]), np.array([[0.1, 0.0], [0.0, 0.1]]))
    np.testing.assert_allclose(u, [[0.6, 1.0], [-1.0, 0.2]])
    assert core.counters.clipped_samples == 2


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
    with pytest.raises(ValueError, match='2 channels'):
        DriveCore(DriveConfig(), 2).drive(np.zeros((3, 1)))
