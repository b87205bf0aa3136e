"""The aliases of the mesh orders above fs/2 in Q's reference (presets.alias_orders, the plant's
``alias_orders``, the controller's ``passive_refs``).

At 857.8 rpm 25 f_m is 9 Hz from fs: the alias of 14 f_m (5604 Hz) falls 9 Hz from 11 f_m
(4403 Hz). Without the alias channels that line stays in e_s and the identification ends with
S_hat at 11 f_m worse than S itself is large (Delta S > 0 dB, measured +5.7 dB); with them Q
predicts it and S_hat at 11 f_m is as good as at the neighbouring orders (measured -17.8 dB).
"""

from __future__ import annotations

import numpy as np
import pytest

from avc_bringup import pipeline
from avc_bringup.presets import alias_orders, gearbox_run_config
from secondary_path_id.identifier import delta_s_at_db

RPM = 857.8
FM = 28 * RPM / 60.0


def test_alias_orders_cover_the_run_speeds() -> None:
    assert alias_orders([500.0], 10_000.0, 6500.0) == (22, 23, 24, 25, 26, 27)
    assert alias_orders([1000.0], 10_000.0, 6500.0) == (11, 12, 13)
    assert alias_orders([500.0, 1000.0], 10_000.0, 6500.0) == tuple(range(11, 28))
    cfg = gearbox_run_config()
    assert cfg.plant_options['alias_orders'] == (22, 23, 24, 25, 26, 27)
    assert cfg.controller_options['passive_refs'] == 12
    off = gearbox_run_config(alias_max_hz=None)
    assert 'alias_orders' not in off.plant_options
    assert 'passive_refs' not in off.controller_options


@pytest.mark.parametrize('aliases', [False, True])
def test_the_alias_channels_keep_the_alias_out_of_the_identification(aliases) -> None:
    cfg = gearbox_run_config(plant_options={'rpm': RPM}, duration_s=0.03,
                             alias_max_hz=6500.0 if aliases else None)
    cores = pipeline.build_cores(cfg)
    res = pipeline.run(cfg, progress=False)
    s_true = cores.plant.secondary_path(2048)
    at_11, at_9 = delta_s_at_db(s_true, res.s_hat, [11 * FM, 9 * FM], cfg.fs)
    if aliases:
        assert at_11 < -12.0 and at_9 < -20.0, (at_11, at_9)
        x = res.x
        assert x.shape[1] == 2 * (11 + len(cfg.plant_options['alias_orders']))
        w = cores.controller.w
        assert np.all(w[:, 22:, :] == 0.0)  # W never uses Q's channels
    else:
        assert at_11 > 0.0, at_11  # the failure this mechanism removes
