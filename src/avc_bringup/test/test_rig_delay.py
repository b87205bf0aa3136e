"""A rig's I/O delay in the cores: the bulk delay of the secondary-path model (controller and
identifier ``s_hat_delay``), the delay compensation of W, the step rule
(anc_controller.rig_delay), the pipeline's ``io_delay_frames`` and the launcher's adaptation of
a graph swapped to the hardware bridge. In process; no ROS."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from actuator_driver.backends import buffer_delay_frames
from anc_controller.fxlms import AdaptiveController, ControllerConfig
from anc_controller.rig_delay import delayed_gain_bound, rig_adaptation
from avc_bringup import launcher
from avc_bringup.pipeline import RunConfig, run
from avc_common import kernels
from avc_common.fir import SampleDelay
from secondary_path_id.identifier import IdentifierConfig, OnlineIdentifier, delta_s_db


def tail_db(result) -> float:
    e, d = result.e[-5000:], result.d[-5000:]
    return float(10 * np.log10(np.mean(d ** 2) / np.mean(e ** 2)))


def test_sample_delay_delays_across_frames_of_any_length() -> None:
    rng = np.random.default_rng(0)
    x = rng.standard_normal((500, 3))
    line = SampleDelay(3, 37)
    parts, a = [], 0
    for n in (1, 5, 36, 37, 38, 100, 283):
        parts.append(line.push(x[a:a + n]))
        a += n
    out = np.concatenate(parts)
    assert np.array_equal(out[:37], np.zeros((37, 3)))
    assert np.array_equal(out[37:], x[:500 - 37])
    assert SampleDelay(2, 0).push(x[:4, :2]) is not None


@pytest.mark.parametrize('fast', [False, True] if kernels.ENABLED else [False])
def test_the_identifier_identifies_the_path_after_the_bulk_delay(fast: bool) -> None:
    """A path z^-D S (D = 250 > L_s = 16): with s_hat_delay = D the 16 taps converge to S."""
    rng = np.random.default_rng(3)
    j = k = 2
    s_true = rng.standard_normal((k, j, 6)) * 0.5
    delay = 250
    cfg = IdentifierConfig(taps=16, mu_s=0.05, probe='constant', probe_variance=1.0, use_q=False,
                           gate=False, s_hat_delay=delay, seed=4)
    ident = OnlineIdentifier(cfg, j, k, fast=fast)
    applied = SampleDelay(j, delay)
    hist = np.zeros((5, j))
    for _ in range(200):
        v = ident.probe(100)
        full = np.concatenate((hist, applied.push(v)))
        e = np.stack([sum(np.convolve(full[:, jj], s_true[kk, jj])[5:105] for jj in range(j))
                      for kk in range(k)], axis=1)
        hist = full[-5:]
        ident.update(e + 0.01 * rng.standard_normal(e.shape), v)
    padded = np.zeros((k, j, 16))
    padded[..., :6] = s_true
    assert delta_s_db(padded, ident.s_hat) < -30.0


def test_the_controller_pads_the_estimate_into_the_delayed_model() -> None:
    """s_hat_delay D with an L_s estimate = a controller of D + L_s taps given the estimate
    behind D zeros: the same outputs and the same W, sample for sample."""
    rng = np.random.default_rng(5)
    i, j, k, ls, delay = 2, 2, 2, 8, 30
    base = ControllerConfig(method='modified', taps_w=4, taps_q=4, mu_w=0.01)
    a = AdaptiveController(dataclasses.replace(base, s_hat_delay=delay), i, j, k, ls)
    b = AdaptiveController(base, i, j, k, ls + delay)
    s_hat = rng.standard_normal((k, j, ls)) * 0.3
    padded = np.concatenate((np.zeros((k, j, delay)), s_hat), axis=2)
    for _ in range(12):
        x = rng.standard_normal((50, i))
        out_a, out_b = a.control(x, s_hat), b.control(x, padded)
        assert np.array_equal(out_a.y, out_b.y) and np.array_equal(out_a.q, out_b.q)
        e = rng.standard_normal((50, k))
        a.update(e, e, e)
        b.update(e, e, e)
    assert np.array_equal(a.w, b.w)
    with pytest.raises(ValueError, match='s_hat'):
        a.control(rng.standard_normal((50, i)), padded)


@pytest.mark.skipif(not kernels.ENABLED, reason='numba kernels disabled')
def test_delay_compensation_is_the_same_in_both_forms() -> None:
    cfg = RunConfig(plant='fir-benchmark', frame=100, duration_s=0.4, io_delay_frames=2)
    ctl = cfg.controller_config()
    assert ctl.delay_compensation and ctl.s_hat_delay == 200
    rng = np.random.default_rng(8)
    forms = [AdaptiveController(ctl, 1, 1, 1, 32, fast=f) for f in (False, True)]
    s_hat = rng.standard_normal((1, 1, 32)) * 0.2
    for _ in range(20):
        x = rng.standard_normal((100, 1))
        outs = [c.control(x, s_hat) for c in forms]
        np.testing.assert_allclose(outs[0].y, outs[1].y, rtol=1e-12, atol=1e-14)
        e = rng.standard_normal((100, 1))
        for c in forms:
            c.update(e, e, e)
    np.testing.assert_allclose(forms[0].w, forms[1].w, rtol=1e-10, atol=1e-14)


def test_the_delayed_gain_bound_and_the_step_rule() -> None:
    assert delayed_gain_bound(0) == pytest.approx(2.0)
    assert delayed_gain_bound(2) == pytest.approx(2 * math.sin(math.pi / 10))
    # the bound is the stability limit of x[k+1] = x[k] - g x[k-d]: just below it decays,
    # just above it grows
    for d in (1, 2, 4):
        for g, stable in ((0.97 * delayed_gain_bound(d), True), (1.03 * delayed_gain_bound(d),
                                                                  False)):
            x = [1.0] * (d + 1)
            for _ in range(3000):
                x.append(x[-1] - g * x[-1 - d])
            assert (abs(x[-1]) < 1e-3) == stable, (d, g)
    lms = ControllerConfig(method='modified', mu_w=0.01)
    assert rig_adaptation(lms, 0, 100) == {}
    out = rig_adaptation(lms, 2, 100)
    assert out == {'s_hat_delay': 200, 'delay_compensation': True,
                   'mu_w': pytest.approx(0.01 * math.sin(math.pi / 10))}
    newton = ControllerConfig(method='modified', w_step='newton', mu_w=0.2, taps_w=1, taps_q=1)
    assert rig_adaptation(newton, 4, 300)['mu_w'] == pytest.approx(0.2 * math.sin(math.pi / 18))
    plain = ControllerConfig(method='eriksson', mu_w=0.01)
    assert 'delay_compensation' not in rig_adaptation(plain, 2, 100)


def test_the_fir_benchmark_with_a_two_frame_delay_is_controlled_only_when_adapted() -> None:
    """The pipeline's io_delay_frames = 2 (the loopback rig's delay): adapted as the launcher
    adapts a rig, the error reaches the numerical floor as in lock-step; with the delay not
    modelled (S_hat's 32 taps cannot reach the path) it is not controlled at all."""
    adapted = run(RunConfig(plant='fir-benchmark', frame=100, duration_s=3.0,
                            io_delay_frames=2))
    assert not adapted.diverged and tail_db(adapted) > 200.0
    unmodelled = run(RunConfig(plant='fir-benchmark', frame=100, duration_s=3.0,
                               io_delay_frames=2,
                               controller_options={'s_hat_delay': 0},
                               identifier_options={'s_hat_delay': 0}))
    assert tail_db(unmodelled) < 10.0


def test_buffer_delay_frames_of_the_backends() -> None:
    assert buffer_delay_frames('loopback', {}) == 2
    assert buffer_delay_frames('loopback', {'io_delay_frames': 5}) == 5
    assert buffer_delay_frames('portaudio', {}) == 2
    assert buffer_delay_frames('portaudio', {'prefill_frames': 3}) == 4
    assert buffer_delay_frames('nidaqmx', {}) == 3
    assert buffer_delay_frames('nope', {'io_delay_frames': 'x'}) == 2


def test_the_launcher_adapts_a_graph_swapped_to_the_bridge() -> None:
    g = launcher.load_graph('gearbox')
    launcher.apply_overrides(g, ['plant.backend_options={io_delay_frames: 3}'], 2.0, (),
                             'hardware', 'loopback')
    ctl, ident, plant = g.node('controller'), g.node('identifier'), g.node('plant')
    assert ctl.parameters['s_hat_delay'] == ident.parameters['s_hat_delay'] == 3 * 300
    assert ctl.parameters['delay_compensation'] is True
    scaled = 0.2 * delayed_gain_bound(3) / 2
    assert ctl.parameters['mu_w'] == pytest.approx(scaled)
    launcher.apply_overrides(g)  # start_graph applies the overrides again: scaled once only
    assert ctl.parameters['mu_w'] == pytest.approx(scaled)
    # 20 orders and the aliases of 22-27 f_m (Q's only), cos/sin each
    assert plant.parameters['num_references'] == ctl.parameters['num_references'] == 52
    # the user's own setting wins
    g = launcher.load_graph('gearbox')
    launcher.apply_overrides(g, ['controller.s_hat_delay=0'], 2.0, (), 'hardware', 'loopback')
    assert g.node('controller').parameters['s_hat_delay'] == 0
    assert g.node('identifier').parameters['s_hat_delay'] == 600
    # lock-step: nothing changes
    g = launcher.load_graph('gearbox')
    launcher.apply_overrides(g, [], 2.0)
    assert g.node('controller').parameters['s_hat_delay'] == 0


@pytest.mark.parametrize('fast', [False, True] if kernels.ENABLED else [False])
def test_a_frame_not_identified_keeps_the_probe_aligned(fast: bool) -> None:
    """Free-running, a frame may pass without identification (its error came in a burst): with
    ``advance`` the probe lines move on by it and the next frames pair each error with the
    probe that made it; skipping the frame instead pairs the next D samples (the bulk delay)
    with the probe of a frame too early, which throws S_hat back (-45 to -6 dB here) until the
    delay line holds only frames after the gap."""
    rng = np.random.default_rng(9)
    s_true = rng.standard_normal((1, 1, 6)) * 0.5
    padded = np.zeros((1, 1, 16))
    padded[..., :6] = s_true

    def identify(advance: bool) -> float:
        cfg = IdentifierConfig(taps=16, mu_s=0.05, probe='constant', probe_variance=1.0,
                               use_q=False, gate=False, s_hat_delay=200, seed=4)
        ident = OnlineIdentifier(cfg, 1, 1, fast=fast)
        applied, hist = SampleDelay(1, 200), np.zeros((5, 1))
        worst = -np.inf
        for f in range(30):
            v = ident.probe(100)
            full = np.concatenate((hist, applied.push(v)))
            e = np.convolve(full[:, 0], s_true[0, 0])[5:105, None]
            hist = full[-5:]
            if f == 20:  # this frame is not identified (its probe was driven)
                if advance:
                    ident.advance(v)
                else:
                    ident._pending = None  # nothing moves on
                continue
            ident.update(e, v)
            if f > 20:
                worst = max(worst, delta_s_db(padded, ident.s_hat))
        return worst

    assert identify(True) < -40.0
    assert identify(False) > -15.0
