"""Loop-gain tracking of the controller (``gain_track``, anc_controller.fxlms.LoopGainTracker):
the estimate on synthetic signals, when it acts and when not, the compiled form against the
numpy form, and the block core at N = 1 against the per-sample reference loop."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.signal import lfilter

from anc_controller.fxlms import AdaptiveController, ControllerConfig, LoopGainTracker
from avc_bringup.pipeline import RunConfig, run
from avc_bringup.reference_loop import loop_params_of, run_loop
from avc_common import kernels
from gear_plant_sim.fir_benchmark import P_EQ18, S_EQ18

FS = 10_000.0


def synthetic(rho: float, n: int = 3000, moving: bool = True, noise: float = 0.1, seed: int = 0):
    """r: cos/sin of a tone; z = a tone whose amplitude ramps (outside the span of r) or not;
    e = 0.7 r_0 + rho z + noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(n)
    r = np.stack((np.cos(0.2 * t), np.sin(0.2 * t)), axis=1)
    amp = 1.0 + (t / n if moving else 0.0)
    z = (amp * np.cos(0.2 * t + 0.4))[:, None]
    e = 0.7 * r[:, :1] + rho * z + noise * rng.standard_normal((n, 1))
    return r, z, e


def feed(tracker: LoopGainTracker, r, z, e, frame: int = 100) -> list[float]:
    out = []
    for a in range(0, len(r), frame):
        got = tracker.update(r[a:a + frame], z[a:a + frame], e[a:a + frame])
        if got is not None:
            out.append(got)
            tracker.rho = got
    return out


def tracker() -> LoopGainTracker:
    return LoopGainTracker(2, 1, memory=1000.0, reg=1e-5, info=10.0, t_min=5.0, band=2.0)


def test_estimate_and_when_it_acts() -> None:
    tr = tracker()
    # it acts as soon as the estimate is significant (its std <= 1/sqrt(info) = 0.32) ...
    assert feed(tr, *synthetic(3.0))[0] == pytest.approx(3.0, abs=0.35)
    rho, _t, info = tr.last
    assert rho == pytest.approx(3.0, rel=0.02) and info > 100.0  # ... and is closer later
    tr = tracker()
    assert feed(tr, *synthetic(-1.0))[0] == pytest.approx(-1.0, abs=0.35)
    assert tr.last[0] == pytest.approx(-1.0, abs=0.05)
    assert feed(tracker(), *synthetic(1.5)) == []  # inside the band: left to the loop
    assert feed(tracker(), *synthetic(0.3)) == []  # a fall: never raises the step
    tr = tracker()
    assert feed(tr, *synthetic(3.0, moving=False)) == []  # z in the span of r: no information
    assert tr.last is None or tr.last[2] < 10.0
    assert feed(tracker(), *synthetic(3.0, noise=30.0)) == []  # not significant


def test_config_needs_the_control_term() -> None:
    cfg = ControllerConfig(gain_track=True, q_control=False)
    with pytest.raises(ValueError, match='gain_track needs'):
        AdaptiveController(cfg, 1, 1, 1, 8)
    with pytest.raises(ValueError, match='gain_track needs'):
        AdaptiveController(dataclasses.replace(cfg, q_control=True, method='eriksson'), 1, 1,
                           1, 8)


def fir_change(frame: int, change: str, samples: int, change_at_s: float) -> RunConfig:
    return RunConfig(method='modified', frame=frame, duration_s=samples / FS,
                     probe_variance=0.01, change_at_s=change_at_s, change=change,
                     controller_options={'gain_track': True})


@pytest.mark.skipif(not kernels.ENABLED, reason='numba kernels disabled')
def test_compiled_form_equals_numpy_form(monkeypatch) -> None:
    """FIR benchmark, N = 10, a sign flip: the tracker acts; both forms act on the same
    frames with the same gains (and the same signals, to rounding)."""
    cfg = fir_change(10, 'sign-flip', 12000, 1.0)
    fast = run(cfg, progress=False)
    monkeypatch.setattr(kernels, 'ENABLED', False)
    slow = run(cfg, progress=False)
    assert fast.loop_gain_events, 'the tracker should act in this case'
    assert [k for k, _ in fast.loop_gain_events] == [k for k, _ in slow.loop_gain_events]
    np.testing.assert_allclose([g for _, g in fast.loop_gain_events],
                               [g for _, g in slow.loop_gain_events], rtol=1e-9)
    scale = np.max(np.abs(fast.d))
    np.testing.assert_allclose(fast.e, slow.e, rtol=0, atol=1e-8 * scale)
    np.testing.assert_allclose(fast.y, slow.y, rtol=0, atol=1e-8 * scale)


def test_block_core_at_n1_equals_the_per_sample_loop() -> None:
    samples = 3000
    cfg = fir_change(1, 'sign-flip', samples, 0.15)
    t = np.arange(samples) / FS
    x = np.sin(2 * np.pi * 500 * t)[:, None]
    d = lfilter(P_EQ18, 1.0, x[:, 0])[:, None]
    probe = np.random.default_rng(4).standard_normal((samples, 1))
    res = run(cfg, reference=x, disturbance=d, probe_source=probe, progress=False)
    s_true = S_EQ18.reshape(1, 1, -1)
    ref = run_loop(loop_params_of(cfg), x, d, s_true, probe, s_after=-s_true,
                   change_at=cfg.change_sample)
    assert res.loop_gain_events, 'the tracker should act in this case'
    assert [k for k, _ in res.loop_gain_events] == [k for k, _ in ref['gain_events']]
    np.testing.assert_allclose([g for _, g in res.loop_gain_events],
                               [g for _, g in ref['gain_events']], rtol=1e-9)
    scale = np.max(np.abs(d))
    np.testing.assert_allclose(res.e, ref['e'], rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(res.y, ref['y'], rtol=0, atol=1e-9 * scale)
