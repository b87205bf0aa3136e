"""The per-order guard of the Newton step (anc_controller.order_guard) and its use by
AdaptiveController: an order the model cannot control is switched off alone."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from anc_controller.fxlms import AdaptiveController, ControllerConfig
from anc_controller.order_guard import OrderGuard
from avc_common.fir import SampleDelay, TapDelayLine, fir_apply

W1, W2 = 0.4, 1.1  # the two orders [rad/sample]
N = 64  # frame


def test_the_amplitude_is_the_line_of_the_order_in_the_error() -> None:
    """A_b^2 of a line E cos(w n + phi) against the order's cos/sin pair is E^2, any phase,
    any reference amplitude; the other order's line does not leak into it."""
    t = np.arange(4096)
    guard = OrderGuard(4, 2, 4.0, 64)
    for c, e1, e2, phi in ((1.0, 0.7, 0.0, 0.3), (0.2, 1.5, 2.0, 2.0), (3.0, 0.0, 0.5, -1.0)):
        x = c * np.stack([np.cos(W1 * t), np.sin(W1 * t), np.cos(W2 * t), np.sin(W2 * t)], 1)
        eps = np.stack([e1 * np.cos(W1 * t + phi) + e2 * np.cos(W2 * t),
                        np.zeros_like(t, dtype=float)], 1)
        np.testing.assert_allclose(guard.amplitudes(x, eps), [e1 ** 2, e2 ** 2], atol=2e-3)


def test_trips_hold_fourfold_and_a_converged_order_is_forgiven() -> None:
    """An order that stands 9x (power) above its baseline whenever its W is live trips every
    time it is retried; each hold is four times the last (up to hold_max); the frames held
    at W = 0 include the one after the last held step. Once it converges, it is forgiven."""
    guard = OrderGuard(2, 2, 4.0, 20)
    t = np.arange(N)
    x = np.stack([np.cos(W1 * t), np.sin(W1 * t)], 1)
    zero = True  # frame 0 runs without control: the baseline
    for f in range(60):
        amp = 1.0 if zero else 3.0
        eps = np.stack([amp * np.cos(W1 * t + 0.5), np.zeros(N)], 1)
        zero = bool(guard.observe(x, eps, np.array([zero]), f)[0])
    trips = [s for s, _ in guard.events]
    assert trips[0] == 1
    assert list(np.diff(trips)) == [3, 6, 18, 22]  # held 1, 4, 16, then hold_max = 20
    assert guard.trips[0] == len(trips)
    live = np.stack([0.1 * np.cos(W1 * t), np.zeros(N)], 1)
    guard.observe(x, live, np.array([False]), 61)  # 20 dB below the baseline: converged
    assert guard.trips[0] == 0
    with pytest.raises(ValueError, match='factor'):
        OrderGuard(2, 2, 1.0, 4)


def test_a_baseline_holds_only_at_its_frequency() -> None:
    """An order 9x above its baseline trips at the baseline's frequency, and not once the
    speed has moved it by more than freq_tol (its level there was never measured); the
    frequency is read from the cos/sin pair."""
    t = np.arange(N)
    pair = lambda w: np.stack([np.cos(w * t), np.sin(w * t)], 1)  # noqa: E731
    line = lambda w, a: np.stack([a * np.cos(w * t + 0.2), np.zeros(N)], 1)  # noqa: E731
    for w_now, tripped in ((W1 * 1.01, True), (W1 * 1.05, False)):
        guard = OrderGuard(2, 2, 4.0, 20, freq_tol=0.02)
        np.testing.assert_allclose(guard.frequencies(pair(W1)), [W1], rtol=1e-12)
        guard.observe(pair(W1), line(W1, 1.0), np.array([True]), 0)
        guard.observe(pair(w_now), line(w_now, 3.0), np.array([False]), 1)
        assert bool(guard.events) is tripped, w_now
    assert np.isnan(guard.baseline[0])  # void at the new speed: not guarded until reset
    single = OrderGuard(2, 1, 4.0, 20)  # one channel per block: no frequency, baseline holds
    assert np.all(np.isnan(single.frequencies(pair(W1))))


def _reversed_at_w2(s: np.ndarray) -> np.ndarray:
    """S_hat equal to S at W1 and to -S at W2 (a model reversed at one order only)."""
    lags = np.arange(s.shape[-1])
    s_hat = s.copy()
    for k in range(s.shape[0]):
        for j in range(s.shape[1]):
            resp = lambda taps, w: np.sum(taps * np.exp(-1j * w * lags))  # noqa: E731
            r1, r2 = resp(s[k, j], W1), resp(s[k, j], W2)
            lhs = np.vstack([np.cos(W1 * lags), -np.sin(W1 * lags),
                             np.cos(W2 * lags), -np.sin(W2 * lags)])
            want = np.array([r1.real, r1.imag, -r2.real, -r2.imag])
            s_hat[k, j] = np.linalg.lstsq(lhs, want, rcond=None)[0]
    return s_hat


def _loop(fast: bool, guard: float, frames: int = 60, delay_frames: int = 0,
          mu: float = 0.5) -> tuple[AdaptiveController, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(7)
    s = rng.standard_normal((2, 2, 8))
    cfg = ControllerConfig(method='fxlms', taps_w=1, taps_q=1, mu_w=mu, gate=False,
                           watchdog_factor=0.0, w_step='newton', newton_reg=1e-6,
                           order_guard=guard, order_guard_hold=16,
                           s_hat_delay=delay_frames * N)
    ctl = AdaptiveController(cfg, 4, 2, 2, 8, fixed_s_hat=_reversed_at_w2(s), fast=fast)
    io = SampleDelay(2, delay_frames * N)  # a rig's I/O delay, modelled by s_hat_delay
    t = np.arange(frames * N)
    x_all = np.stack([np.cos(W1 * t), np.sin(W1 * t), np.cos(W2 * t), np.sin(W2 * t)], 1)
    d_all = np.stack([np.sin(W1 * t + 1) + 0.3 * np.cos(W2 * t),
                      0.5 * np.cos(W1 * t) - np.sin(W2 * t + 2)], 1)
    plant = TapDelayLine(2, 8)  # the true path S acting on the drive
    e_all = np.zeros_like(d_all)
    for f in range(frames):
        sl = slice(f * N, (f + 1) * N)
        y = ctl.control(x_all[sl]).y
        e = d_all[sl] + fir_apply(plant.push(io.push(y)), s)
        ctl.update(e, e, e)
        e_all[sl] = e
    return ctl, x_all, e_all


def _orders(x: np.ndarray, e: np.ndarray, d_lines: np.ndarray) -> np.ndarray:
    """Each order's line in the last 8 frames over its uncontrolled level (power ratio)."""
    last = slice(len(x) - 8 * N, len(x))
    return OrderGuard(4, 2, 4.0, 1).amplitudes(x[last], e[last]) / d_lines


def test_an_order_the_model_reverses_is_switched_off_alone() -> None:
    """S_hat right at one order and reversed at the other: without the guard the reversed
    order grows without bound; with it, that order is held off (its line at most a few times
    its uncontrolled level) while the other is cancelled, in both controller forms alike."""
    d_lines = np.array([1.0 + 0.25, 0.09 + 1.0])  # A^2 of each order in d, summed over sensors
    _, x, e = _loop(False, 0.0)
    free = _orders(x, e, d_lines)
    assert free[1] > 1e6  # diverged
    ctl_np, x, e = _loop(False, 4.0)
    guarded = _orders(x, e, d_lines)
    assert guarded[0] < 1e-3  # order 1: cancelled by > 30 dB
    assert guarded[1] < 4.0 * 4.0  # order 2: off most of the time, briefly retried
    assert ctl_np.order_guard.events and {b for _, b in ctl_np.order_guard.events} == {1}
    assert np.all(ctl_np.w[:, 2:, :] == 0.0) or ctl_np.order_guard.hold[1] == 0
    ctl_fast, _, e_fast = _loop(True, 4.0)
    np.testing.assert_allclose(e_fast, e, rtol=1e-8, atol=1e-10)
    assert ctl_fast.order_guard.events == ctl_np.order_guard.events


def test_through_a_delay_the_guard_waits_for_the_drive_in_the_pipe() -> None:
    """The same loop through an I/O delay of 2 frames (modelled, s_hat_delay = 2 N): the error
    of a frame is made by the W of 2 frames before, so a baseline is measured only when the
    order's W was zero in all of them, and a held order does not trip again on the line its old
    drive still makes. The reversed order is held off, the other cancelled, both forms alike
    (before: the baseline was taken with the old drive still acting, at the diverged level,
    and the order was never switched off again: -20 dB at 16 f_m, the drive at 200 N, on the
    gearbox at 500 rpm through the loopback rig)."""
    d_lines = np.array([1.0 + 0.25, 0.09 + 1.0])
    ctl, x, e = _loop(False, 4.0, frames=120, delay_frames=2, mu=0.15)
    guarded = _orders(x, e, d_lines)
    assert guarded[0] < 1e-3, guarded
    assert guarded[1] < 4.0 * 4.0, guarded
    assert {b for _, b in ctl.order_guard.events} == {1}
    trips = [k for k, _ in ctl.order_guard.events]
    assert all(b - a > 2 * N for a, b in itertools.pairwise(trips)), trips  # none while held
    ctl_fast, _, e_fast = _loop(True, 4.0, frames=120, delay_frames=2, mu=0.15)
    np.testing.assert_allclose(e_fast, e, rtol=1e-8, atol=1e-10)
    assert ctl_fast.order_guard.events == ctl.order_guard.events
