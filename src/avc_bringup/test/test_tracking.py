"""Tracking abrupt secondary-path changes (issue 7): the default modified FxLMS re-identifies
and re-converges where the paper's plain algorithm fails (FIR benchmark, change at 1 s of 2 s).
bench/fir_robustness_scan.py runs the same over 10 seeds and at N = 1.

On the gearbox (issue 7, acceptance item 2): the default configuration with the actuators'
force constant x 0.3 or x 3 at 2 s of control does not diverge and is back above 20 / 30 / 20 dB
at f_m / 2 f_m / 3 f_m within 2 s (the speed-step criterion of ``./avc demo``); the loop gain is
rescaled once, up (the tracker) or down (the fall estimate); without the loop-gain tracking the
x 3 diverges, without the fall estimate the x 0.3 leaves 2 f_m below its level.
bench/gearbox_gain_step.py runs 10 seeds."""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

from avc_bringup import metrics, spectra
from avc_bringup.pipeline import RunConfig, RunResult, run
from avc_bringup.presets import gearbox_three_orders_config


def tail_attenuation(method: str, change: str, variance: float, seed: int = 0) -> float | None:
    cfg = RunConfig(method=method, probe_variance=variance, seed=seed, frame=10, duration_s=2.0,
                    change_at_s=1.0, change=change)
    res = run(cfg, progress=False)
    assert np.all(np.isfinite(res.u))  # never a non-finite drive, diverged or not
    if res.diverged:
        return None
    return metrics.attenuation_db(res.e, res.d, tail=0.25)  # the last 0.5 s


@pytest.mark.parametrize('change', ['sign-flip', 'delay6', 'gain0.3', 'gain3'])
@pytest.mark.parametrize('variance', [0.001, 0.01, 0.1])
def test_default_method_reconverges_after_a_path_change(change, variance) -> None:
    att = tail_attenuation('modified', change, variance)
    assert att is not None and att >= 40.0, att


def test_plain_algorithm_fails_where_the_default_tracks() -> None:
    att = tail_attenuation('modified-plain', 'sign-flip', 0.01)
    assert att is None or att < 0.0


# ------------------------------------------------------------------------------ the gearbox
GEARBOX_REQUIRED = np.array([20.0, 30.0, 20.0])  # dB at f_m, 2 f_m, 3 f_m (issue 4)
CHANGE_AT_S = 2.0
F_M = 28 * 500.0 / 60.0


def gearbox_gain_step(change: str, seed: int, **overrides) -> RunResult:
    """The default gearbox run (500 rpm, 'modified', 1 s pre-identification) with the gain
    change at 2 s of 4.1 s of control (340 whole frames of 150, as the graph needs)."""
    cfg = gearbox_three_orders_config(seed=seed, duration_s=4.1, change_at_s=CHANGE_AT_S,
                                      change=change, **overrides)
    return run(cfg, progress=False)


def reconverge_s(res: RunResult) -> float | None:
    """Trailing 0.5 s windows (hop 0.05 s) wholly after the change: time from the change to the
    end of the first from which every line at both sensors stays at or above its requirement."""
    a = round(CHANGE_AT_S * res.fs)
    times, att = spectra.attenuation_vs_time(res.e[a:], res.d[a:], res.fs, F_M, (1, 2, 3),
                                             window_s=0.5, hop_s=0.05)
    return spectra.convergence_time(times, att, GEARBOX_REQUIRED)


@pytest.mark.parametrize('seed', [0, 5])
@pytest.mark.parametrize('change', ['gain0.3', 'gain3'])
def test_gearbox_reconverges_after_an_actuator_gain_change(change: str, seed: int) -> None:
    res = gearbox_gain_step(change, seed)
    a = round(CHANGE_AT_S * res.fs)
    before = spectra.attenuation_db(res.e[:a], res.d[:a], res.fs, F_M, (1, 2, 3), 0.5)
    msg = f'{change}, seed {seed}: before {before.round(1).tolist()}'
    assert np.all(before >= GEARBOX_REQUIRED[:, None]), msg
    assert not res.diverged and np.all(np.isfinite(res.e)), msg
    assert np.max(np.abs(res.u)) < 200.0, msg  # never at the force limit
    assert np.std(res.e[-5000:]) < 1.1 * np.std(res.d[-5000:]), msg
    t = reconverge_s(res)
    after = spectra.attenuation_db(res.e, res.d, res.fs, F_M, (1, 2, 3), 0.5)
    msg += f', after {after.round(1).tolist()}, re-converged after {t} s, loop gain ' \
           f'{res.loop_gain_events}'
    assert t is not None and t <= 2.0, msg
    (k, rho), = res.loop_gain_events  # one rescale within a few frames of the change
    if change == 'gain3':  # the tracker
        assert 0 < k / res.fs - CHANGE_AT_S < 0.1 and 2.4 < rho < 4.5, msg
    else:  # the fall estimate, sized by the level meter: the gain fell to 0.3 of the loop's
        assert 0 < k / res.fs - CHANGE_AT_S < 0.2 and 0.2 < rho < 0.4, msg


def test_gearbox_fall_sized_by_the_level_meter() -> None:
    # seed 3, x 0.3: the estimate's own reading (0.52) leaves the W step at 0.6 of the rate the
    # loop had (it ran at 1.45 x S_hat's gain along W) and the f_m line ends at 16.9 dB; sized
    # by the level meter (the gain after over the gain before: 0.28) it ends at 21.1 dB
    runs = {level: gearbox_gain_step('gain0.3', 3, controller_options={'gain_fall_level': level})
            for level in (True, False)}
    for level, res in runs.items():
        assert not res.diverged and len(res.loop_gain_events) == 1, (level, res.loop_gain_events)
    (_, rho), = runs[True].loop_gain_events
    (_, rho_own), = runs[False].loop_gain_events
    assert 0.2 < rho < 0.35 and rho_own > 0.45, (rho, rho_own)
    f_m = {level: spectra.attenuation_db(res.e, res.d, res.fs, F_M, (1,), 0.5).min()
           for level, res in runs.items()}
    assert f_m[True] >= 20.0 > f_m[False], f_m


def test_gearbox_fall_without_the_fall_estimate() -> None:
    # seed 0, x 0.3: the loop is left at 0.3 of its gain; it re-converges (stable), more slowly
    # (1.45 s against 0.85 s) and with 2 f_m well below its level before (49 against 56 dB)
    res = gearbox_gain_step('gain0.3', 0, controller_options={'gain_fall': False})
    assert not res.diverged and res.loop_gain_events == []
    a = round(CHANGE_AT_S * res.fs)
    before = spectra.attenuation_db(res.e[:a], res.d[:a], res.fs, F_M, (1, 2, 3), 0.5)
    after = spectra.attenuation_db(res.e, res.d, res.fs, F_M, (1, 2, 3), 0.5)
    assert np.min(after[1]) < np.min(before[1]) - 5.0, (before.round(1), after.round(1))


@pytest.mark.filterwarnings('ignore::RuntimeWarning')  # ||W|| overflows: it does diverge
def test_gearbox_gain3_diverges_without_the_loop_gain_tracking() -> None:
    # (and without the ungated divergence watchdog, which alone catches it by backing off the
    # W step: test_watchdog.py)
    res = gearbox_gain_step('gain3', 0, controller_options={'gain_track': False,
                                                            'watchdog_ungated': False})
    assert res.diverged or np.max(np.abs(res.u)) >= 200.0
