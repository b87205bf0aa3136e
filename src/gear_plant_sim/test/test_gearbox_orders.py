"""GearboxPlant order options: the cut-off taper of the tacho amplitudes (``order_cutoff_hz``,
``order_fade_hz``, :func:`order_taper`), the amplitude fade over speed changes
(``reference_fade``), exact linear speed ramps (``speed_ramps``), and the default options'
bitwise agreement with the former constant-speed phase formula."""

from __future__ import annotations

import numpy as np
import pytest

from gear_plant_sim.gearbox import GearboxPlant
from gear_plant_sim.gearbox.plant import order_taper

Z = 28  # teeth: f_m = Z rpm / 60
ORDERS = tuple(range(1, 20))  # 19 f_m = 4433 Hz at 500 rpm


def fm(rpm: float) -> float:
    return Z * rpm / 60.0


def amplitudes(x: np.ndarray) -> np.ndarray:
    """(n, H) amplitude sqrt(cos^2 + sin^2) of each reference pair."""
    return np.sqrt(x[:, 0::2] ** 2 + x[:, 1::2] ** 2)


def run(plant: GearboxPlant, parts, u=None, speeds=None):
    """Step ``plant`` through frames of the lengths ``parts`` (``speeds``: {sample: rpm} set at
    that frame boundary); return the references, errors, mesh phases and the rpm at each frame
    start."""
    speeds = dict(speeds or {})
    xs, es, ph, rpms = [], [], [], []
    a = 0
    for m in parts:
        if a in speeds:
            plant.set_speed(speeds.pop(a))
        rpms.append((a, plant.rpm, plant.mesh_frequency))
        xs.append(plant.reference(m))
        um = np.zeros((m, 2)) if u is None else u[a:a + m]
        pf = plant.step(um)
        es.append(pf.error)
        ph.append(pf.extras['mesh_phase'][:, 0])
        a += m
    assert not speeds, 'a speed change fell inside a frame'
    return np.concatenate(xs), np.concatenate(es), np.concatenate(ph), rpms


# ------------------------------------------------------------------------- the taper
def test_order_taper_values() -> None:
    cut, fade = 4500.0, 700.0
    f = np.array([0.0, 1000.0, 3799.0, 3800.0, 4150.0, 4500.0, 4500.1, 6000.0])
    t = order_taper(f, cut, fade)
    np.testing.assert_allclose(t[:4], 1.0, rtol=0, atol=1e-15)  # up to cutoff - fade
    assert t[4] == pytest.approx(0.5, abs=1e-15)  # the band's middle
    np.testing.assert_array_equal(t[5:], 0.0)  # at and above the cut-off
    # a raised cosine in between: monotone, within [0, 1], symmetric about the middle
    band = np.linspace(3800.0, 4500.0, 71)
    tb = order_taper(band, cut, fade)
    assert np.all(np.diff(tb) <= 0.0) and np.all((tb >= 0.0) & (tb <= 1.0))
    np.testing.assert_allclose(tb + tb[::-1], 1.0, atol=1e-12)
    np.testing.assert_allclose(order_taper(3975.0, cut, fade),
                               0.5 - 0.5 * np.cos(np.pi * 0.75), rtol=1e-14)
    # no cut-off: ones, the shape of f
    np.testing.assert_array_equal(order_taper(f, None, 0.0), np.ones_like(f))
    np.testing.assert_array_equal(order_taper(f, None, 700.0), np.ones_like(f))
    # fade 0: a step at the cut-off (1 below, 0 at and above)
    np.testing.assert_array_equal(order_taper(f, cut, 0.0), [1, 1, 1, 1, 1, 0, 0, 0])


def test_reference_amplitudes_equal_the_taper() -> None:
    """The amplitude of every cos/sin pair of the tacho reference is the taper at h f_m (unit
    gain), or the 'inverse-s' amplitude times it; after a set_speed without fade, the taper at
    the new f_m at once."""
    p = GearboxPlant(harmonics=ORDERS, order_cutoff_hz=4500.0, order_fade_hz=700.0)
    want = order_taper(fm(500.0) * np.array(ORDERS), 4500.0, 700.0)
    assert 0.0 < want[-1] < 1.0 and want[0] == 1.0  # 19 f_m is in the band
    np.testing.assert_allclose(amplitudes(p.reference(64)), np.broadcast_to(want, (64, 19)),
                               rtol=1e-13)
    np.testing.assert_allclose(p.reference_gains, want, rtol=1e-15)
    np.testing.assert_allclose(p.order_taper(fm(500.0) * np.array(ORDERS)), want, rtol=0)
    p.step(np.zeros((64, 2)))
    p.set_speed(1000.0)
    want2 = order_taper(fm(1000.0) * np.array(ORDERS), 4500.0, 700.0)
    assert want2[9] == 0.0 and want2[8] > 0.0  # 10 f_m = 4667 Hz is cut off
    np.testing.assert_allclose(amplitudes(p.reference(32)), np.broadcast_to(want2, (32, 19)),
                               rtol=1e-13, atol=1e-15)
    # with 'inverse-s': the amplitude 1/sigma_max(S(h f_m)) times the taper
    h = (1, 2, 3, 17, 18)
    inv = GearboxPlant(harmonics=h, reference_gain='inverse-s').reference_gains
    q = GearboxPlant(harmonics=h, reference_gain='inverse-s', order_cutoff_hz=4500.0,
                     order_fade_hz=700.0)
    np.testing.assert_allclose(q.reference_gains,
                               inv * order_taper(fm(500.0) * np.array(h), 4500.0, 700.0),
                               rtol=1e-12)
    np.testing.assert_allclose(amplitudes(q.reference(8))[0], q.reference_gains, rtol=1e-12)


# ------------------------------------------------------------------------- the fade
FADE = 250
FADE_PARTS = {
    'frames of 100': [100] * 8,
    'frames of 50': [50] * 16,
    'uneven': [7, 93, 200, 1, 99, 37, 63, 300],
}


def _fade_run(parts):
    p = GearboxPlant(harmonics=ORDERS, order_cutoff_hz=4500.0, order_fade_hz=700.0,
                     reference_fade=FADE)
    x, _, _, _ = run(p, parts, speeds={300: 1000.0})
    return amplitudes(x), p


@pytest.mark.parametrize('name', FADE_PARTS)
def test_reference_fade_is_linear_over_n_samples(name) -> None:
    """After set_speed at sample 300 the amplitude of every order moves linearly from the old
    to the new taper over FADE samples: a_k = old + min((k - 299)/FADE, 1) (new - old)."""
    a, p = _fade_run(FADE_PARTS[name])
    old = order_taper(fm(500.0) * np.array(ORDERS), 4500.0, 700.0)
    new = order_taper(fm(1000.0) * np.array(ORDERS), 4500.0, 700.0)
    k = np.arange(len(a))
    t = np.clip((k - 299) / FADE, 0.0, 1.0)[:, None]
    np.testing.assert_allclose(a, old + t * (new - old), rtol=0, atol=1e-12)
    # a crossing order (10 f_m: 2333 Hz -> 4667 Hz, beyond the cut-off) fades 1 -> 0
    assert a[299, 9] == 1.0 and a[300, 9] == pytest.approx(1.0 - 1.0 / FADE, abs=1e-12)
    assert a[300 + FADE - 1, 9] == pytest.approx(0.0, abs=1e-12)
    # continuous: no sample-to-sample change beyond the fade's own slope
    assert np.max(np.abs(np.diff(a, axis=0))) <= 1.0 / FADE + 1e-12
    np.testing.assert_allclose(p.reference_gains, new, rtol=1e-15)


def test_reference_fade_does_not_depend_on_the_frame_partition() -> None:
    ref, _ = _fade_run(FADE_PARTS['frames of 100'])
    for name in ('frames of 50', 'uneven'):
        a, _ = _fade_run(FADE_PARTS[name])
        np.testing.assert_allclose(a, ref, rtol=0, atol=1e-13)


def test_reference_fade_restarted_mid_fade_stays_continuous() -> None:
    """A second speed change during a fade starts a new fade from the amplitude reached."""
    for parts in ([100] * 9, [40, 260, 1, 99, 200, 300]):
        p = GearboxPlant(harmonics=ORDERS, order_cutoff_hz=4500.0, order_fade_hz=700.0,
                         reference_fade=FADE)
        x, _, _, _ = run(p, parts, speeds={300: 1000.0, 400: 500.0})
        a = amplitudes(x)
        assert np.max(np.abs(np.diff(a, axis=0))) <= 1.0 / FADE + 1e-12
        # back at the 500 rpm amplitudes FADE samples after the second change
        old = order_taper(fm(500.0) * np.array(ORDERS), 4500.0, 700.0)
        np.testing.assert_allclose(a[400 + FADE - 1:], np.broadcast_to(old, a[649:].shape),
                                   atol=1e-12)
        # the new fade starts where the first had got to (100 samples in: 1 - 100/FADE)
        assert a[399, 9] == pytest.approx(1.0 - 100.0 / FADE, abs=1e-12)


def test_no_fade_is_a_step_and_first_frame_is_not_faded() -> None:
    p = GearboxPlant(harmonics=ORDERS, order_cutoff_hz=4500.0, order_fade_hz=700.0)
    a = amplitudes(run(p, [100, 100], speeds={100: 1000.0})[0])
    assert a[99, 9] == 1.0 and a[100, 9] == 0.0
    # a set_speed before the first frame (sample 0) applies at once even with a fade
    q = GearboxPlant(harmonics=ORDERS, order_cutoff_hz=4500.0, order_fade_hz=700.0,
                     reference_fade=FADE)
    q.set_speed(1000.0)
    assert amplitudes(q.reference(10))[0, 9] == 0.0


# ------------------------------------------------------------------------- default options
@pytest.mark.parametrize('gain', ['unit', 'inverse-s'])
def test_default_options_are_bitwise_the_former_formula(gain) -> None:
    """Without the new options the reference is bitwise cos/sin(2 pi ((h frac) % 1)) of the
    former constant-speed phase psi = c_a + f_m h (k - k_a) (anchor moved by set_speed), and
    the errors are those of the stepper driven by that phase."""
    kw = dict(harmonics=(1, 2, 5, 12), reference_gain=gain, psi0=0.3)
    p = GearboxPlant(**kw)
    twin = GearboxPlant(**kw)  # stepped by hand with the former phase formula
    R, fsR = p.R, p.fs * p.R
    u = 20.0 * np.random.default_rng(4).standard_normal((900, 2))
    anchor_c, anchor_k, fm_h = 0.3, 0, fm(500.0) / fsR
    a = 0
    for f, m in enumerate([150, 150, 77, 223, 300]):
        if f == 3:
            p.set_speed(1000.0)
            anchor_c = anchor_c + fm_h * np.float64(a * R - anchor_k)
            anchor_k, fm_h = a * R, fm(1000.0) / fsR
        x = p.reference(m)
        psi = anchor_c + fm_h * (a * R + R * np.arange(m) - anchor_k).astype(np.float64)
        frac = psi - np.floor(psi)
        want = np.empty((m, 8))
        for j, h in enumerate(kw['harmonics']):
            arg = 2.0 * np.pi * ((h * frac) % 1.0)
            g = 1.0 if gain == 'unit' else float(p.reference_gains[j])
            want[:, 2 * j] = g * np.cos(arg)
            want[:, 2 * j + 1] = g * np.sin(arg)
        np.testing.assert_array_equal(x, want)
        pf = p.step(u[a:a + m])
        # the former step: c at the n R + 1 sub-step boundaries, then the same stepping
        k = np.arange(a * R, (a + m) * R + 1)
        c = anchor_c + fm_h * (k - anchor_k).astype(np.float64)
        np.testing.assert_array_equal(p._phase(k), c)
        sch = twin.stepper.schedule(c)
        out = twin._advance('_z', np.clip(u[a:a + m], -twin._u_max, twin._u_max), sch)
        twin._n += m
        np.testing.assert_array_equal(pf.error, out['sensors'][:, 2:4])
        np.testing.assert_array_equal(pf.extras['mesh_phase'][:, 0], frac)
        a += m


# ------------------------------------------------------------------------- speed ramps
RAMP = ((500, 1500, 1000.0),)


def test_ramp_phase_is_continuous_and_its_frequency_linear() -> None:
    p = GearboxPlant(speed_ramps=RAMP, psi0=0.2)
    R, fsR = p.R, p.fs * p.R
    ks, ke = 500 * R, 1500 * R
    k = np.arange(0, 2000 * R + 1)
    c = p._phase(k)
    f = np.diff(c) * fsR  # mean frequency over sub-step k .. k + 1 [Hz]
    f0, f1 = fm(500.0), fm(1000.0)
    kk = k[:-1]
    want = np.where(kk < ks, f0, np.where(kk >= ke, f1,
                                          f0 + (f1 - f0) * (kk - ks + 0.5) / (ke - ks)))
    np.testing.assert_allclose(f, want, rtol=1e-9)
    # continuous at the start and the end: the second difference never exceeds the ramp's
    # slope (a step of the phase or of its frequency would show here)
    slope = (f1 - f0) / (ke - ks)
    assert np.max(np.abs(np.diff(f))) <= slope * (1.0 + 1e-6)
    # the exact quadratic: phase at the ramp's end = start + mean frequency x duration
    c_s = 0.2 + fm(500.0) / fsR * ks
    assert c[ks] == pytest.approx(c_s, rel=1e-14)
    assert c[ke] == pytest.approx(c_s + 0.5 * (f0 + f1) / fsR * (ke - ks), rel=1e-14)
    assert c[ke] == pytest.approx(c[ke - 1] + (f1 - 0.5 * slope) / fsR, rel=1e-14)


@pytest.mark.parametrize('frame', [100, 70])
def test_rpm_and_mesh_frequency_follow_the_ramp_frame_by_frame(frame) -> None:
    """plant.rpm / mesh_frequency at each frame start: the ramp's speed at that sample."""
    p = GearboxPlant(speed_ramps=((500, 1500, 1000.0), (1500, 1800, 600.0)))
    _, _, _, rpms = run(p, [frame] * (2100 // frame))
    for a, rpm, f in rpms:
        if a <= 500:
            want = 500.0
        elif a < 1500:
            want = 500.0 + 500.0 * (a - 500) / 1000
        elif a < 1800:
            want = 1000.0 - 400.0 * (a - 1500) / 300
        else:
            want = 600.0
        assert rpm == pytest.approx(want, rel=1e-12), a
        assert f == pytest.approx(fm(want), rel=1e-12), a


def test_ramp_run_does_not_depend_on_the_frame_partition() -> None:
    """Frames of 100 vs 300 (and uneven): the same reference (unit gain, no taper: the phase
    alone), mesh phase and errors, bit for bit."""
    ramps = ((450, 1350, 1000.0), (1800, 2400, 700.0))
    u = 20.0 * np.random.default_rng(0).standard_normal((3000, 2))
    ref = run(GearboxPlant(speed_ramps=ramps, reference_gain='unit'), [100] * 30, u)[:3]
    for parts in ([300] * 10, [7, 93, 451, 1, 1000, 448, 1000]):
        got = run(GearboxPlant(speed_ramps=ramps, reference_gain='unit'), parts, u)[:3]
        for g, r in zip(got, ref, strict=True):
            np.testing.assert_array_equal(g, r)


def test_set_speed_during_and_after_a_ramp() -> None:
    """set_speed inside a ramp: the phase stays continuous and the ramp goes on from the new
    speed to its end rpm; set_speed after the ramp: constant speed from there."""
    p = GearboxPlant(speed_ramps=RAMP)
    R, fsR = p.R, p.fs * p.R
    _, _, _, rpms = run(p, [100] * 25, speeds={1000: 700.0, 2000: 600.0})
    f = np.diff(p._phase(np.arange(2000 * R, 2500 * R + 1))) * fsR
    np.testing.assert_allclose(f, fm(600.0), rtol=1e-9)
    by = {a: rpm for a, rpm, _ in rpms}
    assert by[1000] == 700.0
    assert by[1200] == pytest.approx(700.0 + 300.0 * 200 / 500, rel=1e-12)
    assert by[1500] == pytest.approx(1000.0, rel=1e-12) and by[1900] == pytest.approx(1000.0)
    assert by[2000] == 600.0 and by[2400] == 600.0
    # the phase of the ramp continued from 700 rpm (a fresh run, before a second set_speed
    # replaces the segments)
    q = GearboxPlant(speed_ramps=RAMP)
    run(q, [100] * 10)
    ks, ke = 1000 * R, 1500 * R
    c_before = q._phase(np.array([ks - 1, ks]))
    q.set_speed(700.0)
    k = np.arange(ks, 1600 * R + 1)
    c = q._phase(k)
    assert c[0] == c_before[1]  # continuous at the set_speed
    # the last sub-step before it was on the original ramp (750 rpm at sample 1000)
    f_last = fm(500.0) + (fm(1000.0) - fm(500.0)) * (ks - 0.5 - 500 * R) / (1000 * R)
    assert (c[0] - c_before[0]) * fsR == pytest.approx(f_last, rel=1e-9)
    f = np.diff(c) * fsR
    kk = k[:-1]
    want = np.where(kk >= ke, fm(1000.0), fm(700.0) + (fm(1000.0) - fm(700.0))
                    * (kk - ks + 0.5) / (ke - ks))
    np.testing.assert_allclose(f, want, rtol=1e-9)


def test_set_speed_before_a_ramp_and_reset() -> None:
    """A speed change before a ramp: the ramp starts from the new speed; reset restarts the
    schedule from the constructor's speed and phase."""
    p = GearboxPlant(speed_ramps=((1000, 1400, 1000.0),), psi0=0.1)
    c0 = p._phase(np.arange(0, 2000 * p.R, 97))
    _, _, _, rpms = run(p, [200] * 8, speeds={400: 600.0})
    by = {a: rpm for a, rpm, _ in rpms}
    assert by[800] == 600.0
    assert by[1200] == pytest.approx(600.0 + 400.0 * 200 / 400, rel=1e-12)
    assert by[1400] == pytest.approx(1000.0, rel=1e-12)
    p.reset()
    assert p.rpm == 500.0 and p.sample_index == 0
    np.testing.assert_array_equal(p._phase(np.arange(0, 2000 * p.R, 97)), c0)
    assert run(p, [200] * 7)[3][-1][1] == pytest.approx(750.0, rel=1e-12)


@pytest.mark.parametrize('ramps', [
    ((0, 100, 600.0), (50, 200, 700.0)),  # overlapping
    ((200, 300, 600.0), (0, 100, 700.0)),  # not sorted
    ((100, 100, 600.0),),  # start == end
    ((200, 100, 600.0),),  # start > end
    ((10.5, 100, 600.0),),  # non-integer start
    ((10, 100.5, 600.0),),  # non-integer end
    ((-10, 100, 600.0),),  # before sample 0
    ((0, 100, 0.0),),  # rpm 0
    ((0, 100, -600.0),),  # negative rpm
    ((0, 100, float('nan')),),
    ((0, 100, 40000.0),),  # beyond the model's range (f_m/(fs R) >= max_phase_step)
    ((0, 100),),  # malformed
    ((0, 100, 600.0, 1),),
], ids=lambda r: repr(r))
def test_bad_ramps_raise(ramps) -> None:
    with pytest.raises(ValueError):
        GearboxPlant(speed_ramps=ramps)


def test_good_ramp_edge_cases() -> None:
    # adjacent ramps, float samples that are integers, a ramp from sample 0, a slow-down
    p = GearboxPlant(speed_ramps=((0, 100, 600.0), (100.0, 200.0, 400.0)))
    _, _, _, rpms = run(p, [50] * 5)
    assert [r for _, r, _ in rpms] == pytest.approx([500.0, 550.0, 600.0, 500.0, 400.0],
                                                    rel=1e-12)
    # just inside the model's range
    top = GearboxPlant().params.max_phase_step * 40000.0 * 60.0 / Z
    GearboxPlant(speed_ramps=((0, 10, 0.999 * top),))
    with pytest.raises(ValueError):
        GearboxPlant(speed_ramps=((0, 10, 1.001 * top),))


@pytest.mark.parametrize('kw', [
    {'order_cutoff_hz': 0.0},
    {'order_cutoff_hz': -100.0},
    {'order_cutoff_hz': 5000.1},  # above fs / 2
    {'order_cutoff_hz': float('nan')},
    {'order_cutoff_hz': 4500.0, 'order_fade_hz': -1.0},
    {'order_cutoff_hz': 4500.0, 'order_fade_hz': 4500.1},  # wider than the cut-off
    {'order_fade_hz': 100.0},  # a fade without a cut-off
    {'order_fade_hz': float('nan'), 'order_cutoff_hz': 4500.0},
    {'reference_fade': -1},
], ids=lambda kw: repr(kw))
def test_bad_cutoff_and_fade_raise(kw) -> None:
    with pytest.raises(ValueError):
        GearboxPlant(**kw)


def test_cutoff_and_fade_edges_are_accepted() -> None:
    p = GearboxPlant(order_cutoff_hz=5000.0, order_fade_hz=5000.0, reference_fade=0)
    assert p.order_cutoff_hz == 5000.0 and p.order_fade_hz == 5000.0
    q = GearboxPlant(order_cutoff_hz=4500.0)  # fade 0: a step
    np.testing.assert_array_equal(q.order_taper(np.array([4499.0, 4500.0])), [1.0, 0.0])
