"""The Newton step of W (anc_controller.newton) and its use by AdaptiveController."""

from __future__ import annotations

import numpy as np
import pytest

from anc_controller.fxlms import AdaptiveController, ControllerConfig
from anc_controller.newton import newton_direction, peak_bounded_fraction
from avc_common.fir import TapDelayLine, fir_apply


def _problem(rng: np.random.Generator, m: int = 200, k: int = 2, j: int = 2, i: int = 4):
    xf2 = rng.standard_normal((m * k, j * i))
    e0 = rng.standard_normal((m, k))
    return xf2, e0, (j, i, 1)


def test_one_full_step_is_the_least_squares_solution() -> None:
    rng = np.random.default_rng(0)
    xf2, e0, shape = _problem(rng)
    w2 = np.zeros((shape[0], shape[1]))
    step = newton_direction(xf2, e0, w2, np.ones(shape[1]), shape, 2, 0.0)
    want = np.linalg.lstsq(xf2, -e0.reshape(-1), rcond=None)[0]
    np.testing.assert_allclose(-step.reshape(-1), want, rtol=1e-9, atol=1e-12)


def test_the_step_is_scale_free_per_block() -> None:
    """Scaling one block's filtered references (a weak path) by 1e-3 scales its W by 1e3 and
    changes nothing else: every order converges at the same rate."""
    rng = np.random.default_rng(1)
    xf2, e0, shape = _problem(rng)
    w2 = np.zeros((shape[0], shape[1]))
    p = np.ones(shape[1])
    base = newton_direction(xf2, e0, w2, p, shape, 2, 1e-3)
    cols = np.zeros((shape[0], shape[1]), dtype=bool)
    cols[:, 2:4] = True  # block 1 (channels 2, 3) for both actuators
    scaled = xf2.copy()
    scaled[:, cols.reshape(-1)] *= 1e-3
    weak = newton_direction(scaled, e0, w2, p, shape, 2, 1e-3)
    np.testing.assert_allclose(weak[cols.reshape(shape[0], -1)] * 1e-3,
                               base[cols.reshape(shape[0], -1)], rtol=1e-6)
    np.testing.assert_allclose(weak[~cols], base[~cols], rtol=1e-6)


def test_a_faded_order_is_cancelled_in_proportion_to_its_weight() -> None:
    """A block with reference amplitude c (power c^2) converges to about c x its cancelling
    W times the amplitude (the fade term c (1 - c) of the effort weight); c = 0: W leaks."""
    rng = np.random.default_rng(2)
    n, k = 400, 2
    t = np.arange(n)
    s = rng.standard_normal((k, 2)) + 1j * rng.standard_normal((k, 2))  # 2x2 path at the tone
    d_line = rng.standard_normal(k) + 1j * rng.standard_normal(k)
    for c in (1.0, 0.5, 0.1):
        x = c * np.stack([np.cos(0.3 * t), np.sin(0.3 * t)], axis=1)  # one order, amplitude c
        z = (x[:, 0] - 1j * x[:, 1]) / c if c else np.zeros(n)  # e^{-i w t}
        # filtered references: the response of W[j, i] at sensor k is Re(s[k, j] conj(...))
        xf = np.empty((n, k, 2, 2))
        for jj in range(2):
            xf[:, :, jj, 0] = np.real(np.outer(c * np.conj(z), s[:, jj]))
            xf[:, :, jj, 1] = np.real(np.outer(-1j * c * np.conj(z), s[:, jj]))
        d = np.real(np.outer(np.conj(z), d_line))
        w = np.zeros((2, 2))
        for _ in range(30):
            e = d + np.einsum('nkji,ji->nk', xf, w)
            step = newton_direction(xf.reshape(n * k, 4), e, w, np.mean(x * x, axis=0),
                                    (2, 2, 1), 2, 1e-6)
            w -= 0.5 * step
        e = d + np.einsum('nkji,ji->nk', xf, w)
        cancelled = 1.0 - np.sqrt(np.mean(e ** 2) / np.mean(d ** 2))
        assert cancelled == pytest.approx(c, abs=0.1), c  # per direction: lambda / (lambda + delta)
    w = np.ones((2, 2))
    step = newton_direction(np.zeros((2 * n, 4)), np.zeros((n, 2)), w, np.zeros(2),
                            (2, 2, 1), 2, 1e-6)
    np.testing.assert_allclose(step, w)  # no reference: pure leakage, W <- (1 - mu) W


def _two_orders(gains: tuple[float, float], n: int = 600):
    """Two orders (cos/sin pairs at 0.3 and 0.7 rad/sample) through random 2 x 2 paths scaled
    by ``gains``, lines of equal size: filtered-reference rows, d, and the references' power."""
    rng = np.random.default_rng(4)
    t = np.arange(n)
    xf = np.zeros((n, 2, 2, 4))  # (n, k, j, i)
    d = np.zeros((n, 2))
    for b, (w, g) in enumerate(zip((0.3, 0.7), gains, strict=True)):
        s = g * (rng.standard_normal((2, 2)) + 1j * rng.standard_normal((2, 2)))
        z = np.exp(1j * w * t)
        for jj in range(2):
            xf[:, :, jj, 2 * b] = np.real(np.outer(z, s[:, jj]))
            xf[:, :, jj, 2 * b + 1] = np.real(np.outer(-1j * z, s[:, jj]))
        d += np.real(np.outer(z, rng.standard_normal(2) + 1j * rng.standard_normal(2)))
    return xf, d, np.ones(4) * 0.5


def _cancelled(xf: np.ndarray, d: np.ndarray, w: np.ndarray, block: int) -> float:
    """Fraction of order ``block``'s line cancelled by W (its columns only)."""
    cols = slice(2 * block, 2 * block + 2)
    line = np.einsum('nkji,ji->nk', xf[..., cols], w[:, cols])
    lstsq = np.linalg.lstsq(xf[..., cols].reshape(len(d) * 2, -1), d.reshape(-1), rcond=None)[0]
    own = xf[..., cols].reshape(len(d) * 2, -1) @ lstsq  # order b's part of d
    return 1.0 - float(np.linalg.norm(own.reshape(d.shape) + line) / np.linalg.norm(own))


def test_the_force_weight_gives_up_the_weak_orders_first() -> None:
    """A weight on the drive's power (the force limit's) costs the same per newton at every
    order: the order on a path 20x weaker (which needs 20x the force) is given up while the
    strong one stays cancelled. The relative weight reg, raised instead, shrinks both alike.
    force_weight = 0 is the plain step."""
    xf, d, power = _two_orders((1.0, 0.05))
    n = len(d)
    w0 = np.zeros((2, 4))
    xf2 = xf.reshape(n * 2, 2 * 4)
    base = newton_direction(xf2, d, w0, power, (2, 4, 1), 2, 1e-6)
    np.testing.assert_array_equal(
        newton_direction(xf2, d, w0, power, (2, 4, 1), 2, 1e-6, 0.0), base)
    # weights that give up the weak order alike (about 0.3 of its line left cancelled)
    w_force = -newton_direction(xf2, d, w0, power, (2, 4, 1), 2, 1e-6, 3e-3)
    w_rel = -newton_direction(xf2, d, w0, power, (2, 4, 1), 2, 0.3)
    force = _cancelled(xf, d, w_force, 0), _cancelled(xf, d, w_force, 1)
    rel = _cancelled(xf, d, w_rel, 0), _cancelled(xf, d, w_rel, 1)
    assert 0.2 < force[1] < 0.45 and 0.2 < rel[1] < 0.45, (force, rel)
    assert force[0] > 0.95 and rel[0] < 0.4, (force, rel)  # the strong order kept / shrunk


def _loop(fast: bool, w_step: str, frames: int = 12, n: int = 64) -> tuple[np.ndarray, float]:
    """Two tones, 2 x 2 FIR paths with a large spread of gains, S_hat = S."""
    rng = np.random.default_rng(5)
    s = rng.standard_normal((2, 2, 8)) * np.array([[1.0], [0.2]])[None, :, :]
    i = 4
    cfg = ControllerConfig(method='fxlms', taps_w=1, taps_q=1, mu_w=0.5 if w_step == 'newton'
                           else 0.002, gate=False, watchdog_factor=0.0, w_step=w_step,
                           newton_reg=1e-6)
    ctl = AdaptiveController(cfg, i, 2, 2, 8, fixed_s_hat=s, fast=fast)
    t = np.arange(frames * n)
    x_all = np.stack([np.cos(0.4 * t), np.sin(0.4 * t), np.cos(1.1 * t), np.sin(1.1 * t)], 1)
    d_all = np.stack([np.sin(0.4 * t + 1) + 0.3 * np.cos(1.1 * t),
                      0.5 * np.cos(0.4 * t) - np.sin(1.1 * t + 2)], 1)
    plant = TapDelayLine(2, 8)  # the true path S acting on the drive
    e_all = np.zeros_like(d_all)
    for f in range(frames):
        sl = slice(f * n, (f + 1) * n)
        out = ctl.control(x_all[sl])
        y = out.y
        e = d_all[sl] + fir_apply(plant.push(y), s)
        ctl.update(e, e, e)
        e_all[sl] = e
    last = slice((frames - 2) * n, frames * n)
    att = 10 * np.log10(np.mean(d_all[last] ** 2) / np.mean(e_all[last] ** 2))
    return ctl.w.copy(), float(att)


def test_newton_converges_where_lms_is_slow_and_both_forms_agree() -> None:
    w_np, att_newton = _loop(False, 'newton')
    w_fast, att_fast = _loop(True, 'newton')
    np.testing.assert_allclose(w_fast, w_np, rtol=1e-8, atol=1e-10)
    _, att_lms = _loop(True, 'lms')
    assert att_newton > 30.0 and att_fast == pytest.approx(att_newton, abs=1e-6)
    assert att_lms < att_newton - 15.0  # the weak path's direction is seconds away for LMS


def test_newton_refuses_what_it_replaces() -> None:
    for bad in ({'leak_w': 1e-3}, {'normalized': True}):
        cfg = ControllerConfig(taps_w=1, taps_q=1, w_step='newton', **bad)
        with pytest.raises(ValueError, match='newton'):
            AdaptiveController(cfg, 2, 2, 2, 8)


def _limited_loop(force_limit: float, frames: int = 40, n: int = 64):
    """Two tones through 2 x 2 FIR paths with a partial notch at the second (singular values
    1.37 / 1.15 at the first tone, 0.44 / 0.11 at the second), the Newton step with a force
    limit: the drive's peak per frame, W's force weight, and the fraction of each tone's line
    left in e."""
    notch = np.array([1.0, -2.0 * 0.9 * np.cos(1.1), 0.81])
    h = np.convolve([1.0, 0.5], notch)
    s = np.zeros((2, 2, 8))
    s[0, 0, :4], s[1, 1, 1:5] = h, h
    s[0, 1, :2], s[1, 0, :2] = [0.3, -0.2], [-0.2, 0.1]
    cfg = ControllerConfig(method='fxlms', taps_w=1, taps_q=1, mu_w=0.5, gate=False,
                           watchdog_factor=0.0, w_step='newton', newton_reg=1e-6,
                           newton_force_limit=force_limit)
    ctl = AdaptiveController(cfg, 4, 2, 2, 8, fixed_s_hat=s, fast=True)
    t = np.arange(frames * n)
    x_all = np.stack([np.cos(0.4 * t), np.sin(0.4 * t), np.cos(1.1 * t), np.sin(1.1 * t)], 1)
    d_all = np.stack([np.sin(0.4 * t + 1) + np.cos(1.1 * t),
                      0.5 * np.cos(0.4 * t) - np.sin(1.1 * t + 2)], 1)
    plant = TapDelayLine(2, 8)
    peaks, weights, e_all = [], [], np.zeros_like(d_all)
    for f in range(frames):
        sl = slice(f * n, (f + 1) * n)
        y = ctl.control(x_all[sl]).y
        e = d_all[sl] + fir_apply(plant.push(y), s)
        ctl.update(e, e, e)
        e_all[sl] = e
        peaks.append(float(np.abs(y).max()))
        weights.append(ctl.force_weight)
    last = slice((frames - 4) * n, frames * n)

    def line(sig: np.ndarray, w: float) -> float:
        z = np.exp(-1j * w * t[last])
        return float(np.linalg.norm(sig[last].T @ z) * 2 / len(z))

    return (np.array(peaks), np.array(weights),
            [line(e_all, w) / line(d_all, w) for w in (0.4, 1.1)])


def test_the_force_limit_holds_the_drive_and_keeps_the_cheap_order() -> None:
    """With the drive limited to 40 % of the peak that cancels both tones, the drive's peak
    stays at the limit from the first frame on (the peak bound of the step: measured 1.02 x
    the limit at most, the next frame's references being close to this frame's; 2.5 x in the
    first frames with the force weight alone), the tone on the weak path (which needs the most
    force per unit of line) is given up in part, the cheap one stays cancelled; without a limit
    both are cancelled and the force weight stays 0."""
    free_peaks, free_weights, free_lines = _limited_loop(0.0)
    assert max(free_lines) < 1e-3 and not free_weights.any()
    limit = 0.4 * float(free_peaks[-5:].max())
    peaks, weights, lines = _limited_loop(limit)
    assert peaks.max() <= 1.05 * limit, (peaks.max(), limit)
    assert peaks[-10:].max() <= 1.02 * limit, (peaks[-10:].max(), limit)
    assert weights.max() > 0.0
    assert lines[0] < 0.1 and 0.2 < lines[1] < 0.9, lines


@pytest.mark.parametrize('fast', [False, True])
def test_passive_references_are_left_to_q(fast: bool) -> None:
    """passive_refs: the last channels (an alias tone near the first) take no part in W: W
    equals, bit for bit, that of a controller that never saw them, and stays zero there."""
    rng = np.random.default_rng(5)
    s = 0.5 * rng.standard_normal((2, 2, 8))
    n, frames = 64, 30
    t = np.arange(frames * n)
    x_all = np.stack([np.cos(0.4 * t), np.sin(0.4 * t), np.cos(0.41 * t), np.sin(0.41 * t)], 1)
    d_all = np.stack([np.sin(0.4 * t + 1) + 0.3 * np.cos(0.41 * t),
                      0.5 * np.cos(0.4 * t) - 0.2 * np.sin(0.41 * t)], 1)

    def loop(i: int, passive: int) -> tuple[np.ndarray, np.ndarray]:
        cfg = ControllerConfig(method='fxlms', taps_w=1, taps_q=1, mu_w=0.5, gate=False,
                               watchdog_factor=0.0, w_step='newton', newton_reg=1e-6,
                               passive_refs=passive)
        ctl = AdaptiveController(cfg, i, 2, 2, 8, fixed_s_hat=s, fast=fast)
        plant = TapDelayLine(2, 8)
        ys = []
        for f in range(frames):
            sl = slice(f * n, (f + 1) * n)
            y = ctl.control(x_all[sl, :i]).y
            e = d_all[sl] + fir_apply(plant.push(y), s)
            ctl.update(e, e, e)
            ys.append(y)
        return ctl.w.copy(), np.concatenate(ys)

    w_p, y_p = loop(4, 2)
    w_2, y_2 = loop(2, 0)
    np.testing.assert_array_equal(w_p[:, 2:, :], 0.0)
    np.testing.assert_array_equal(w_p[:, :2, :], w_2)
    np.testing.assert_array_equal(y_p, y_2)
    assert np.abs(w_2).max() > 0.1  # W did adapt


def test_passive_references_need_the_newton_step_and_whole_blocks() -> None:
    for kw, i in (({'w_step': 'lms', 'passive_refs': 2}, 4),
                  ({'w_step': 'newton', 'passive_refs': 1}, 4),
                  ({'w_step': 'newton', 'passive_refs': 4}, 4)):
        cfg = ControllerConfig(taps_w=1, taps_q=1, **kw)
        with pytest.raises(ValueError, match='passive_refs'):
            AdaptiveController(cfg, i, 2, 2, 8)


def test_peak_bounded_fraction() -> None:
    y = np.array([[1.0, -1.0], [0.5, 0.0]])
    assert peak_bounded_fraction(y, np.array([[1.0, 0.0], [0.0, 0.0]]), 1.5) == 0.5
    assert peak_bounded_fraction(y, np.array([[0.0, -2.0], [0.0, 0.0]]), 2.0) == 0.5
    assert peak_bounded_fraction(y, 0.1 * y, 10.0) == 1.0  # within the bound: the whole step
    # already above the bound: a step that lowers the peak is taken, one that raises it is not
    assert peak_bounded_fraction(y, -0.5 * y, 0.5) == 1.0
    assert peak_bounded_fraction(y, 0.5 * y, 0.5) == 0.0
    assert peak_bounded_fraction(y, np.zeros_like(y), 0.5) == 1.0
