"""The divergence watchdog without the identification gate (``watchdog_ungated``, issue 7).

On the gearbox (gate off) the 1 s pre-identified S_hat of seeds 4 and 9 overestimates the path
at f_m, the f_m loop gain is 1.7-2.1 (stable below ~1.6) and, without the watchdog, the loop
runs into the 200 N drive limit within 0.2 s (seed 9) and 0.9 s (seed 4) of control. With it
(on in the gearbox preset) the error power passes 3x its reference, W is reset to zero and the
W step halved, and the loop re-converges. A forced divergence checks the mechanism itself in
both controller forms and against the per-sample reference loop at N = 1.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

from anc_controller.fxlms import AdaptiveController, ControllerConfig
from avc_bringup import spectra
from avc_bringup.pipeline import RunConfig, run
from avc_bringup.presets import gearbox_three_orders_config
from avc_bringup.reference_loop import LoopParams, run_loop
from avc_common import kernels
from gear_plant_sim.fir_benchmark import S_EQ18

FS = 10_000.0
F_M = 28 * 500.0 / 60.0


def forced(fast: bool, **options) -> tuple[AdaptiveController, list[float], list[float]]:
    """A 1x1x1 controller on frames of 20 samples whose error jumps x 10 in frames 30 and 60
    (a forced divergence); return it, ||W|| before each update and the step scale after."""
    cfg = ControllerConfig(gate=False, watchdog_ungated=True, watchdog_ref_factor=2.0,
                           watchdog_tau=20.0, watchdog_memory=2000.0, taps_w=4, taps_q=4,
                           **options)
    ctl = AdaptiveController(cfg, 1, 1, 1, 4, fast=fast)
    rng = np.random.default_rng(1)
    s_hat = np.array([[[0.0, 0.5, 0.2, 0.1]]])
    w_norms, scales = [], []
    n = 20
    for f in range(100):
        t = np.arange(f * n, (f + 1) * n)
        x = np.sin(0.3 * t)[:, None]
        out = ctl.control(x, s_hat)
        level = 10.0 if f in (30, 60) else 1.0
        e = level * (np.sin(0.3 * t + 1.0)[:, None] + 0.1 * rng.standard_normal((n, 1)))
        w_norms.append(ctl.w_norm)
        ctl.update(e, e, e - out.q)
        scales.append(ctl.mu_scale)
    return ctl, w_norms, scales


@pytest.mark.parametrize('fast', [False, True] if kernels.ENABLED else [False])
def test_forced_divergence_resets_w_and_backs_off_the_step(fast) -> None:
    ctl, w_norms, scales = forced(fast)
    assert ctl.resets == 2 and ctl.backoffs == 2, ctl.watchdog_events
    (k1, s1), (k2, s2) = ctl.watchdog_events
    assert (k1, k2) == (31 * 20, 61 * 20)  # at the end of the frame that fired
    assert (s1, s2) == (0.5, 0.25)
    assert scales[k1 // 20 - 1] == 0.5 and scales[-1] == 0.25
    assert w_norms[k1 // 20 - 2] > 0  # W had adapted ...
    assert ctl.w_norm > 0  # ... and adapts again after the resets
    # W was zero right after each reset (the frame that fired made no update)
    assert w_norms[k1 // 20] == 0.0 and w_norms[k2 // 20] == 0.0


def test_step_floor_and_off_switches() -> None:
    ctl, _, _ = forced(False, watchdog_backoff=0.3, watchdog_mu_floor=0.2)
    assert [s for _, s in ctl.watchdog_events] == [0.3, 0.2] and ctl.backoffs == 2
    ctl, _, _ = forced(False, watchdog_mu_floor=0.5)
    assert [s for _, s in ctl.watchdog_events] == [0.5, 0.5] and ctl.backoffs == 1
    # off: not asked for, no factor, or the gate is on (its own watchdog is in force)
    for options in ({'watchdog_ungated': False}, {'watchdog_ref_factor': 0.0}):
        cfg = dataclasses.replace(ControllerConfig(gate=False, watchdog_ungated=True),
                                  **options)
        assert not AdaptiveController(cfg, 1, 1, 1, 4, fast=False).guarded
    assert not AdaptiveController(ControllerConfig(watchdog_ungated=True), 1, 1, 1, 4,
                                  fast=False).guarded


def test_kernel_form_equals_numpy_form() -> None:
    if not kernels.ENABLED:
        pytest.skip('numba kernels disabled')
    slow, w_slow, _ = forced(False)
    fast, w_fast, _ = forced(True)
    assert slow.watchdog_events == fast.watchdog_events
    np.testing.assert_allclose(w_fast, w_slow, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(fast._guard, slow._guard, rtol=1e-10)


def test_block_core_at_n1_equals_the_per_sample_loop() -> None:
    """FIR benchmark, standard FxLMS with the true S (no gate there) and a W step far too large:
    the watchdog fires, backs the step off to its floor, fires again until the restarts are
    stable, and the loop converges; the block cores at N = 1 and the per-sample loop take the
    same decisions on the same samples."""
    samples = 3000
    options = {'watchdog_ungated': True, 'watchdog_ref_factor': 2.0, 'watchdog_tau': 30.0,
               'watchdog_memory': 300.0}
    cfg = RunConfig(method='fxlms-true-s', frame=1, duration_s=samples / FS, mu_w=0.3,
                    controller_options=options)
    t = np.arange(samples) / FS
    x = np.sin(2 * np.pi * 500 * t)[:, None]
    d = 0.5 * np.cos(2 * np.pi * 500 * t)[:, None]  # power from the first sample on
    probe = np.zeros((samples, 1))
    res = run(cfg, reference=x, disturbance=d, probe_source=probe, progress=False)
    values = {}
    for f in dataclasses.fields(LoopParams):
        for src in (cfg.controller_config(), cfg.identifier_config(), cfg):
            if hasattr(src, f.name):
                values[f.name] = getattr(src, f.name)
                break
    values.update(method='fxlms', taps=cfg.taps)
    s_true = S_EQ18.reshape(1, 1, -1)
    s_fixed = np.zeros((1, 1, cfg.taps))
    s_fixed[..., :5] = s_true
    ref = run_loop(LoopParams(**values), x, d, s_true, probe, s_fixed=s_fixed)
    assert len(res.watchdog_events) >= 3, res.watchdog_events
    assert res.watchdog_events == ref['guard_events']
    assert res.watchdog_events[2][1] == 0.125  # the floor
    assert not res.diverged and float(np.max(np.abs(res.e[-500:]))) < 1e-6
    scale = np.max(np.abs(d))
    np.testing.assert_allclose(res.e, ref['e'], rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(res.y, ref['y'], rtol=0, atol=1e-9 * scale)


def test_gearbox_seed_4_no_longer_diverges() -> None:
    """Seed 4 at 500 rpm, no change: the watchdog fires once, W re-converges."""
    res = run(gearbox_three_orders_config(seed=4, duration_s=2.0), progress=False)
    assert not res.diverged
    assert float(np.max(np.abs(res.u))) < 150.0
    assert [s for _, s in res.watchdog_events] == [0.5], res.watchdog_events
    att = spectra.attenuation_db(res.e, res.d, FS, F_M, (1, 2, 3), 0.5).min(axis=1)
    assert att[1] >= 30.0 and att[2] >= 20.0, att


def test_gearbox_seed_9_diverges_without_the_watchdog() -> None:
    cfg = gearbox_three_orders_config(seed=9, duration_s=0.3,
                             controller_options={'watchdog_ungated': False})
    res = run(cfg, progress=False)
    assert res.diverged or not float(np.max(np.abs(res.u))) < 200.0
    res = run(dataclasses.replace(cfg, controller_options={
        **cfg.controller_options, 'watchdog_ungated': True}), progress=False)
    assert len(res.watchdog_events) == 1 and float(np.max(np.abs(res.u))) < 200.0


def test_gearbox_gain3_without_the_tracking_is_caught_by_the_watchdog() -> None:
    """x 3 at 2 s (seed 0) with the loop-gain tracking off: the loop gain 4 diverges, the
    watchdog resets W twice (step x 0.25, loop gain ~1) and the loop re-converges."""
    cfg = gearbox_three_orders_config(seed=0, duration_s=4.1, change_at_s=2.0, change='gain3',
                             controller_options={'gain_track': False})
    res = run(cfg, progress=False)
    assert not res.diverged and float(np.max(np.abs(res.u))) < 200.0
    assert [s for _, s in res.watchdog_events] == [0.5, 0.25], res.watchdog_events
    assert all(2.0 < k / FS < 2.3 for k, _ in res.watchdog_events)
    att = spectra.attenuation_db(res.e, res.d, FS, F_M, (1, 2, 3), 0.5).min(axis=1)
    assert np.all(att >= [20.0, 30.0, 20.0]), att
