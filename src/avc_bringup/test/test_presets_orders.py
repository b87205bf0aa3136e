"""avc_bringup.presets for the every-order gearbox run: ``auto_orders``, ``run_speeds``,
``rpm_track`` / ``mesh_frequency_track``, ``gearbox_run_config(orders=..., cutoff_hz=...)``,
and ``RunConfig.speed_ramps`` (validation, conversion to plant samples)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from avc_bringup.pipeline import RunConfig
from avc_bringup.presets import (
    GEARBOX_CUTOFF_HZ,
    GEARBOX_FADE_HZ,
    GEARBOX_REFERENCE_FADE,
    GEARBOX_REFERENCE_METHOD,
    auto_orders,
    gearbox_run_config,
    mesh_frequency_track,
    rpm_track,
    run_speeds,
)
from gear_plant_sim.gearbox import GearboxPlant

TEETH = 28


# ------------------------------------------------------------------------- auto_orders
@pytest.mark.parametrize('speeds, cutoff, want', [
    ([500.0], 4500.0, 19),  # f_m = 233.3 Hz: 19 f_m = 4433 Hz
    ([1500.0], 4500.0, 6),  # f_m = 700 Hz: 6 f_m = 4200 Hz
    ([1000.0, 500.0, 1500.0], 4500.0, 19),  # the lowest speed counts
    ([1500.0], 4200.0, 5),  # 6 f_m = 4200 Hz is not below the cut-off
    ([1500.0], 4200.1, 6),
    ([250.0], 4500.0, 38),
    ([500.0], 3000.0, 12),
    ([500.0], 233.4, 1),
])
def test_auto_orders(speeds, cutoff, want) -> None:
    assert auto_orders(speeds, cutoff) == tuple(range(1, want + 1))


def test_auto_orders_none_below_the_cutoff() -> None:
    with pytest.raises(ValueError):
        auto_orders([500.0], 233.0)
    with pytest.raises(ValueError):
        auto_orders([1500.0], 700.0)  # f_m itself is at the cut-off


def test_run_speeds() -> None:
    cfg = gearbox_run_config(speed_steps=((0.5, 1000.0),), plant_options={'rpm': 600.0})
    assert run_speeds(cfg) == [600.0, 1000.0]
    cfg = gearbox_run_config(speed_ramps=((0.0, 1.0, 1500.0), (1.0, 2.0, 800.0)))
    assert run_speeds(cfg) == [500.0, 1500.0, 800.0]
    assert run_speeds(RunConfig(plant='gearbox')) == [500.0]  # the preset speed


# ------------------------------------------------------------------------- gearbox_run_config
def test_gearbox_run_config_auto_orders() -> None:
    cfg = gearbox_run_config()
    assert cfg.plant_options['harmonics'] == tuple(range(1, 21))  # 20 f_m = 4667 Hz
    assert cfg.plant_options['order_cutoff_hz'] == GEARBOX_CUTOFF_HZ == 4800.0
    assert cfg.plant_options['order_fade_hz'] == GEARBOX_FADE_HZ
    assert cfg.plant_options['reference_fade'] == GEARBOX_REFERENCE_FADE
    assert cfg.plant_options['reference_gain'] == 'unit'
    # a 1500 rpm-only run
    assert gearbox_run_config(plant_options={'rpm': 1500.0}).plant_options['harmonics'] == \
        tuple(range(1, 7))
    # a ramp or a step down to a lower speed sets the orders by that speed
    assert gearbox_run_config(speed_ramps=((0.0, 2.0, 1500.0),)).plant_options[
        'harmonics'] == tuple(range(1, 21))
    assert gearbox_run_config(plant_options={'rpm': 1500.0},
                              speed_steps=((1.0, 500.0),)).plant_options['harmonics'] == \
        tuple(range(1, 21))
    assert gearbox_run_config(plant_options={'rpm': 1500.0},
                              speed_ramps=((0.5, 1.0, 1000.0),)).plant_options['harmonics'] == \
        tuple(range(1, 11))  # 10 f_m = 4667 Hz at 1000 rpm
    # another cut-off: the plant's taper and the orders follow it
    c = gearbox_run_config(cutoff_hz=3000.0)
    assert c.plant_options['order_cutoff_hz'] == 3000.0
    assert c.plant_options['harmonics'] == tuple(range(1, 13))


def test_gearbox_run_config_explicit_orders() -> None:
    assert gearbox_run_config(orders=(1, 2, 3)).plant_options['harmonics'] == (1, 2, 3)
    # above the cut-off but below Nyquist at the lowest speed: accepted (the taper zeroes it)
    assert gearbox_run_config(orders=(21,)).plant_options['harmonics'] == (21,)  # 4900 Hz
    for bad in [(0,), (1, -2), (22,)]:  # 22 f_m = 5133 Hz > fs / 2 at 500 rpm
        with pytest.raises(ValueError):
            gearbox_run_config(orders=bad)
    # Nyquist at the run's lowest speed: 8 f_m at 1500 rpm = 5600 Hz
    with pytest.raises(ValueError):
        gearbox_run_config(orders=(8,), plant_options={'rpm': 1500.0})
    assert gearbox_run_config(orders=(8,), plant_options={'rpm': 1500.0},
                              speed_steps=((1.0, 500.0),)).plant_options['harmonics'] == (8,)


def test_explicit_plant_harmonics_win() -> None:
    cfg = gearbox_run_config(plant_options={'harmonics': (1, 5)})
    assert cfg.plant_options['harmonics'] == (1, 5)
    cfg = gearbox_run_config(orders=(1, 2, 3), plant_options={'harmonics': (2,)})
    assert cfg.plant_options['harmonics'] == (2,)


def test_gearbox_run_config_overrides_merge_and_identifier() -> None:
    cfg = gearbox_run_config(plant_options={'noise_std': 0.0}, identifier_options={'mu_s': 0.1},
                             duration_s=0.5)
    assert cfg.plant_options['noise_std'] == 0.0 and cfg.plant_options['reference'] == 'tacho'
    assert cfg.duration_s == 0.5
    ident = cfg.identifier_config()
    assert ident.energy_ref == 0.0 and ident.preid_samples == 20000  # 2 s
    assert ident.preid_anneal == 3.0  # annealed after 3 time constants
    # 'modified': the gate (mirrored from the controller) with the normalised step while held
    assert ident.mu_s == 0.1 and ident.normalize_probe and ident.gate
    assert ident.probe_weight == 'q' and ident.held_probe
    ref = gearbox_run_config(method=GEARBOX_REFERENCE_METHOD)
    assert ref.preid_s == 0.0 and ref.identifier_config().energy_ref == 1.0
    assert ref.plant_options['harmonics'] == tuple(range(1, 21))


# ------------------------------------------------------------------------- RunConfig.speed_ramps
def test_speed_ramps_in_plant_samples() -> None:
    cfg = gearbox_run_config(speed_ramps=((0.0, 2.0, 1500.0),))
    cfg.validate()
    assert cfg.preid_samples == 20000
    opts = cfg.gearbox_plant_options()
    assert opts['speed_ramps'] == ((20000, 40000, 1500.0),)
    assert opts['track_disturbance'] is True and opts['harmonics'] == tuple(range(1, 21))
    two = gearbox_run_config(speed_ramps=((0.25, 0.5, 1000.0), (0.5, 1.2345, 700)))
    assert two.gearbox_plant_options()['speed_ramps'] == ((22500, 25000, 1000.0),
                                                          (25000, 32345, 700.0))
    assert isinstance(two.gearbox_plant_options()['speed_ramps'][1][2], float)
    # no pre-identification (the reference method): from sample 0
    ref = gearbox_run_config(method=GEARBOX_REFERENCE_METHOD, speed_ramps=((0.0, 2.0, 1500.0),))
    assert ref.gearbox_plant_options()['speed_ramps'] == ((0, 20000, 1500.0),)
    # none: no key (the plant's default)
    assert 'speed_ramps' not in gearbox_run_config().gearbox_plant_options()


def test_speed_ramps_build_the_plant() -> None:
    """The options make a GearboxPlant whose speed follows the ramp from the start of
    control (sample preid_samples)."""
    cfg = gearbox_run_config(preid_s=0.01, speed_ramps=((0.01, 0.03, 1000.0),),
                             plant_options={'noise_std': 0.0})
    opts = cfg.gearbox_plant_options()
    opts.pop('track_disturbance')
    p = GearboxPlant(fs=cfg.fs, **opts)
    assert p.harmonics == tuple(range(1, 21)) and p.order_cutoff_hz == 4800.0
    for _ in range(3):  # to sample 300 = control sample 200: the middle of the ramp
        p.reference(100)
        p.step(np.zeros((100, 2)))
    assert p.rpm == pytest.approx(750.0, rel=1e-12)


@pytest.mark.parametrize('ramps', [
    ((0.0, 1.0, 600.0), (0.5, 2.0, 700.0)),  # overlapping
    ((1.0, 2.0, 600.0), (0.0, 0.5, 700.0)),  # not sorted
    ((1.0, 1.0, 600.0),),  # end == start
    ((1.0, 0.5, 600.0),),  # end < start
    ((-0.1, 1.0, 600.0),),  # before the start of control
    ((0.0, 1.0, 0.0),),
    ((0.0, 1.0, -500.0),),
    ((0.0, 1.0, float('nan')),),
    ((float('nan'), 1.0, 600.0),),
], ids=lambda r: repr(r))
def test_bad_speed_ramps_raise(ramps) -> None:
    with pytest.raises(ValueError):
        RunConfig(plant='gearbox', speed_ramps=ramps).validate()


def test_speed_ramps_need_the_gearbox() -> None:
    with pytest.raises(ValueError, match='gearbox'):
        RunConfig(plant='fir-benchmark', speed_ramps=((0.0, 1.0, 600.0),)).validate()
    RunConfig(plant='gearbox', speed_ramps=((0.0, 1.0, 600.0), (1.0, 2.0, 700.0))).validate()


# ------------------------------------------------------------------------- rpm_track
def _cfg(**kw) -> RunConfig:
    """A gearbox run with a 0.05 s pre-identification (500 samples, not a multiple of the
    300-sample frame: the frame boundaries of control fall at 100, 400, 700, ...)."""
    return dataclasses.replace(gearbox_run_config(), preid_s=0.05, **kw)


def test_rpm_track_constant_speed() -> None:
    np.testing.assert_array_equal(rpm_track(_cfg(), 50), np.full(50, 500.0))
    c = _cfg(plant_options={'rpm': 800.0, 'harmonics': (1,)})
    np.testing.assert_array_equal(rpm_track(c, 10), np.full(10, 800.0))


@pytest.mark.parametrize('t, at', [
    (0.0, 100),  # the first frame boundary of control: sample 600 of the run
    (0.01, 100),  # on a boundary
    (0.0101, 400),  # just after it: the next one
    (0.0399, 400),
    (0.04, 400),
    (0.0401, 700),
])
def test_rpm_track_of_a_step_lands_on_the_next_frame_boundary(t, at) -> None:
    cfg = _cfg(speed_steps=((t, 1000.0),))
    tr = rpm_track(cfg, 1000)
    np.testing.assert_array_equal(tr[:at], 500.0)
    np.testing.assert_array_equal(tr[at:], 1000.0)
    np.testing.assert_allclose(mesh_frequency_track(cfg, 1000), tr * TEETH / 60.0, rtol=1e-15)
    assert (cfg.preid_samples + at) % cfg.frame == 0


def test_rpm_track_of_steps_and_ramps() -> None:
    cfg = _cfg(speed_ramps=((0.01, 0.03, 1000.0), (0.05, 0.06, 700.0)))
    tr = rpm_track(cfg, 800)
    k = np.arange(800)
    want = np.select([k < 100, k < 300, k < 500, k < 600],
                     [500.0, 500.0 + 500.0 * (k - 100) / 200, 1000.0,
                      1000.0 - 300.0 * (k - 500) / 100], 700.0)
    np.testing.assert_allclose(tr, want, rtol=1e-15)
    # the track shorter than the ramps: cut
    np.testing.assert_allclose(rpm_track(cfg, 200), want[:200], rtol=1e-15)
    steps = _cfg(speed_steps=((0.005, 700.0), (0.0301, 900.0)))
    tr = rpm_track(steps, 1000)
    k = np.arange(1000)  # 550 -> boundary 600 (control 100); 801 -> 900 (control 400)
    np.testing.assert_array_equal(tr, np.select([k < 100, k < 400], [500.0, 700.0], 900.0))


def _plant_rpm(cfg: RunConfig, n_ctl: int) -> dict[int, float]:
    """The plant's rpm at each frame start of control, the speed steps applied as the pipeline
    applies them (at the first frame boundary at or after their sample)."""
    opts = cfg.gearbox_plant_options()
    opts.pop('track_disturbance')
    opts['noise_std'] = 0.0
    p = GearboxPlant(fs=cfg.fs, **opts)
    n_pre, n = cfg.preid_samples, cfg.frame
    speed_at = sorted((n_pre + round(t * cfg.fs), rpm) for t, rpm in cfg.speed_steps)
    out = {}
    total = n_pre + n_ctl
    for f in range(-(-total // n)):
        a = f * n
        m = min(n, total - a)
        while speed_at and speed_at[0][0] <= a:
            p.set_speed(speed_at.pop(0)[1])
        if a >= n_pre:
            out[a - n_pre] = p.rpm
        p.reference(m)
        p.step(np.zeros((m, 2)))
    return out


@pytest.mark.parametrize('kw', [
    {'speed_steps': ((0.0301, 1000.0), (0.07, 600.0))},
    {'speed_ramps': ((0.012, 0.052, 1000.0), (0.07, 0.08, 600.0))},
    {'speed_ramps': ((0.012, 0.052, 1000.0),), 'speed_steps': ((0.06, 700.0),)},  # after
], ids=['steps', 'ramps', 'step after a ramp'])
@pytest.mark.parametrize('frame', [300, 100])
def test_rpm_track_matches_the_plant(kw, frame) -> None:
    cfg = _cfg(frame=frame, **kw)
    tr = rpm_track(cfg, 1300)
    for a, rpm in _plant_rpm(cfg, 1300).items():
        assert tr[a] == pytest.approx(rpm, rel=1e-12), a


def test_a_speed_step_inside_a_ramp_is_refused() -> None:
    """The plant would continue the ramp from the stepped speed; the run refuses the mix."""
    cfg = _cfg(speed_ramps=((0.01, 0.05, 1000.0),), speed_steps=((0.03, 700.0),))
    with pytest.raises(ValueError, match='inside the speed ramp'):
        cfg.validate()
