"""GearboxPlant ``alias_orders``: model-only reference channels for the aliases of the mesh
orders above fs/2 (appended after ``harmonics``; amplitude 1 while h f_m is in (fs/2,
``alias_max_hz``], else 0). What they do for the identification is tested with the preset
(avc_bringup/test/test_presets_aliases.py)."""

from __future__ import annotations

import numpy as np
import pytest

from gear_plant_sim.gearbox import GearboxPlant

FS = 10_000.0


def fm(rpm: float) -> float:
    return 28 * rpm / 60.0


def test_alias_channels_follow_the_orders_and_are_the_sampled_aliases() -> None:
    p = GearboxPlant(harmonics=(1, 2), alias_orders=(22, 23, 30), alias_max_hz=6500.0,
                     order_cutoff_hz=4800.0, order_fade_hz=300.0)
    assert p.num_references == 2 * 5
    x = p.reference(300)
    amp = np.sqrt(x[:, 0::2] ** 2 + x[:, 1::2] ** 2)
    # 500 rpm: 22 f_m = 5133 Hz and 23 f_m = 5367 Hz are modelled, 30 f_m = 7000 Hz is not
    np.testing.assert_allclose(amp[:, :4], 1.0, atol=1e-12)
    np.testing.assert_allclose(amp[:, 4], 0.0, atol=1e-12)
    np.testing.assert_array_equal(p.reference_gains, [1.0, 1.0, 1.0, 1.0, 0.0])
    # the channel of order 22 sampled at fs is the tone at its alias fs - 22 f_m
    n = np.arange(300)
    phase = np.unwrap(np.arctan2(x[:, 5], x[:, 4]))
    f_alias = np.polyfit(n / FS, phase, 1)[0] / (2 * np.pi)
    assert f_alias == pytest.approx(-(FS - 22 * fm(500.0)), rel=1e-9)  # folded: phase falls


def test_alias_amplitudes_follow_a_speed_change() -> None:
    p = GearboxPlant(harmonics=(1,), alias_orders=(11, 22), alias_max_hz=6500.0)
    np.testing.assert_array_equal(p.reference_gains, [1.0, 0.0, 1.0])  # 11 f_m = 2567 Hz
    p.set_speed(1000.0)  # 11 f_m = 5133 Hz, 22 f_m = 10267 Hz
    np.testing.assert_array_equal(p.reference_gains, [1.0, 1.0, 0.0])


@pytest.mark.parametrize('kw', [{'alias_orders': (0,)}, {'alias_max_hz': 5000.0}])
def test_bad_alias_options_raise(kw) -> None:
    with pytest.raises(ValueError, match='alias'):
        GearboxPlant(**{'alias_orders': (22,), **kw})
