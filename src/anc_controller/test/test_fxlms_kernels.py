"""The controller's compiled form (avc_common.kernels) against its numpy form."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from anc_controller.fxlms import AdaptiveController, ControllerConfig
from avc_common import kernels

pytestmark = pytest.mark.skipif(not kernels.ENABLED, reason='numba kernels disabled')

FRAMES = (1, 1, 3, 7, 32, 100, 1, 5, 64, 2)  # changing frame lengths (the lines are resized)
#: Agreement of the two forms relative to the largest output: rounding, amplified by the
#: ill-conditioned LS solves of the first frames (R of rank < I L_q, regularised by delta).
TOL = 1e-8


def drive(cfg: ControllerConfig, fast: bool, shape=(2, 2, 2), rounds: int = 6, seed: int = 0):
    """Run one controller on a fixed synthetic sequence; return its outputs and state."""
    i, j, k = shape
    rng = np.random.default_rng(seed)
    s_hat = rng.standard_normal((k, j, 8)) * 0.3
    ctl = AdaptiveController(dataclasses.replace(cfg), i, j, k, 8, fast=fast)
    outs = []
    t = 0
    for _ in range(rounds):
        for n in FRAMES:
            x = np.sin(0.3 * np.arange(t, t + n))[:, None] + 0.3 * rng.standard_normal((n, i))
            out = ctl.control(x, s_hat)
            e = 0.5 * rng.standard_normal((n, k)) + 0.05 * np.tanh(out.y.sum(axis=1, keepdims=True))
            e_w = e - 0.01 * rng.standard_normal((n, k))
            e_s = e_w - out.q
            ctl.update(e, e_w, e_s)
            outs.append(np.concatenate((out.y.ravel(), out.q.ravel())))
            t += n
    return np.concatenate(outs), ctl


CASES = {
    'default (LS Q, gate)': {},
    'gate opens, watchdog fires': {'gate_ratio': 1e6, 'watchdog_factor': 0.9, 'gate_tau': 5},
    'no gate': {'gate': False},
    'nlms Q, normalised, leaky': {'q_method': 'nlms', 'mu_q': 0.005, 'leak_q': 0.01,
                                  'leak_w': 0.1, 'normalized': True, 'gate': False},
    'nlms Q, plain': {'q_method': 'nlms', 'mu_q': 0.001, 'normalize_q': False,
                      'q_control': False, 'gate': False},
    'adapt_after mid-frame': {'adapt_after': 40, 'gate': False},
    'eriksson': {'method': 'eriksson', 'gate': False},
    'fxlms': {'method': 'fxlms'},
    'decentralised': {'decentralized': True, 'gate_ratio': 1e6, 'watchdog_factor': 0.95,
                      'gate_tau': 3},
    'decentralised nlms': {'decentralized': True, 'q_method': 'nlms', 'mu_q': 0.005,
                           'gate': False},
    'unequal lengths': {'taps_w': 5, 'taps_q': 12},
    'ungated watchdog fires': {'gate': False, 'watchdog_ungated': True,
                               'watchdog_ref_factor': 1.05,
                               'watchdog_tau': 5.0, 'watchdog_memory': 200.0},
}


@pytest.mark.parametrize('name', CASES)
def test_kernels_equal_the_numpy_form(name):
    cfg = ControllerConfig(**CASES[name])
    fast_out, fast = drive(cfg, True)
    ref_out, ref = drive(cfg, False)
    scale = np.max(np.abs(ref_out)) + 1e-300
    np.testing.assert_allclose(fast_out, ref_out, rtol=0, atol=TOL * scale)
    np.testing.assert_allclose(fast.w, ref.w, rtol=0, atol=TOL * (np.abs(ref.w).max() + 1))
    np.testing.assert_allclose(fast.q, ref.q, rtol=0, atol=TOL * (np.abs(ref.q).max() + 1))
    assert fast.resets == ref.resets
    assert fast.watchdog_events == ref.watchdog_events
    assert fast.gate_opened_at == ref.gate_opened_at
    assert fast.samples == ref.samples


def test_gate_case_exercises_the_supervisor():
    _, ctl = drive(ControllerConfig(**CASES['gate opens, watchdog fires']), True)
    assert ctl.gate_opened_at and ctl.resets > 0 and ctl.w_norm > 0
    _, ctl = drive(ControllerConfig(**CASES['ungated watchdog fires']), True)
    assert ctl.guard_resets > 1 and ctl.mu_scale < 1.0


@pytest.mark.parametrize('shape', [(1, 1, 1), (3, 2, 1), (1, 3, 2)])
def test_kernels_equal_the_numpy_form_other_shapes(shape):
    cfg = ControllerConfig(gate_ratio=1e6, watchdog_factor=0.9, gate_tau=5)
    fast_out, _ = drive(cfg, True, shape=shape, rounds=3)
    ref_out, _ = drive(cfg, False, shape=shape, rounds=3)
    np.testing.assert_allclose(fast_out, ref_out, rtol=0,
                               atol=TOL * np.max(np.abs(ref_out)))


def test_same_numbers_every_time_and_int_parameters_accepted():
    cfg = ControllerConfig(watchdog_factor=2, gate_tau=7)  # ints in float fields
    a, _ = drive(cfg, True)
    b, _ = drive(ControllerConfig(watchdog_factor=2.0, gate_tau=7), True)
    np.testing.assert_array_equal(a, b)


def test_read_only_and_strided_inputs():
    ctl = AdaptiveController(ControllerConfig(), 2, 2, 2, 8)
    ref = AdaptiveController(ControllerConfig(), 2, 2, 2, 8, fast=False)
    rng = np.random.default_rng(3)
    s_hat = rng.standard_normal((2, 2, 8))
    s_hat.setflags(write=False)
    for _ in range(5):
        x = rng.standard_normal((6, 4))[:, ::2]  # strided
        x.setflags(write=False)
        a, b = ctl.control(x, s_hat), ref.control(x, s_hat)
        np.testing.assert_allclose(a.y, b.y, rtol=0, atol=1e-12)
        e = rng.standard_normal((6, 2))
        e.setflags(write=False)
        ctl.update(e, e, e)
        ref.update(e, e, e)


def test_errors():
    ctl = AdaptiveController(ControllerConfig(), 2, 2, 2, 8)
    with pytest.raises(RuntimeError):
        ctl.update(np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 2)))
    with pytest.raises(ValueError):
        ctl.control(np.zeros((1, 2)), np.zeros((2, 2, 9)))
    ctl.control(np.zeros((3, 2)), np.zeros((2, 2, 8)))
    with pytest.raises(ValueError):
        ctl.update(np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 2)))


def test_fast_output_is_the_frozen_dataclass() -> None:
    """control()'s output, built without the dataclass __init__, is a normal ControlOutput."""
    from anc_controller.fxlms import ControlOutput
    ctl = AdaptiveController(ControllerConfig(), 2, 2, 2, 8)
    out = ctl.control(np.ones((3, 2)), np.zeros((2, 2, 8)))
    assert type(out) is ControlOutput and out.y.shape == (3, 2) and out.q.shape == (3, 2)
    assert dataclasses.asdict(out).keys() == {'y', 'q'}
    with pytest.raises(dataclasses.FrozenInstanceError):
        out.y = out.q


def test_level_meter_sees_the_same_response_in_both_forms():
    # the meter's steady-state response of W comes from each form's own filtered-x line (the
    # kernels' extended line, the numpy form's window): W of 3 taps, after frames of varying
    # length; 400 idle samples give P
    cfg = ControllerConfig(gate=False, gain_track=True, gain_fall=True, taps_w=3,
                           adapt_after=400)
    _, fast = drive(cfg, True)
    _, ref = drive(cfg, False)
    assert ref._meter.ready and np.abs(ref._z_w).max() > 0.1
    np.testing.assert_allclose(fast._z_w, ref._z_w, rtol=0,
                               atol=TOL * (np.abs(ref._z_w).max() + 1))
