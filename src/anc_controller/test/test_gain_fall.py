"""The fall estimate of the loop gain (``gain_fall``, anc_controller.fxlms.GainFallEstimator) on
a synthetic closed loop: a tone, a scalar plant gain c relative to S_hat, W adapted by block LMS
on the same noisy error. It is quiet while the loop only fluctuates, measures a fall from the
re-convergence that follows it, and never reports a rise or a reversal."""

from __future__ import annotations

import numpy as np
import pytest

from anc_controller.fxlms import (
    AdaptiveController,
    ControllerConfig,
    GainFallEstimator,
    LoopGainMeter,
)

FRAME = 100
OMEGAS = (0.2, 0.45)  # rad/sample: 3.2 and 7.2 periods per frame
AMPLITUDES = (1.0, 0.6)  # reference amplitudes: the second tone adapts at 0.36 of the rate
TAIL = 0.2  # fraction of a frame's control that the plant answers in the next frame


def estimator(memory: float = 1500.0) -> GainFallEstimator:
    return GainFallEstimator(memory=memory, reg=1e-9, info=10.0, t_min=2.0, ratio=0.6)


def closed_loop(gains: list[tuple[int, float]], frames: int, noise: float = 0.05,
                loop_gain: float = 1.0, seed: int = 0, idle: int = 0,
                disturbance: tuple[int, float] = (0, 0.0)):
    """Yield (frame, r, z, e) of a loop with two tones, e = d + c S * y + noise, z = y = W r,
    W <- W - mu r^T e at a per-frame loop gain ``loop_gain`` for c = 1 on the first tone; the
    plant S answers a change of the control in part (TAIL) in the next frame, as the gearbox,
    whose response is longer than S_hat. ``gains``: (frame, c) from that frame on; W = 0 for
    the first ``idle`` frames (the pre-identification); ``disturbance``: (frame, phase shift
    [rad]) of the disturbance from that frame on (a change of the operating point)."""
    rng = np.random.default_rng(seed)
    mu = loop_gain / (FRAME / 2.0)
    w = w_prev = np.zeros(4)
    c = 1.0
    changes = dict(gains)
    for k in range(frames):
        c = changes.get(k, c)
        t = np.arange(k * FRAME, (k + 1) * FRAME)[:, None]
        phase = t * np.asarray(OMEGAS)[None, :]
        amp = np.asarray(AMPLITUDES)
        r = np.hstack((amp * np.cos(phase), amp * np.sin(phase)))
        shift = disturbance[1] if k >= disturbance[0] else 0.0
        d = np.cos(phase + 0.6 + shift) @ np.array([0.8, 0.5])
        z = r @ w
        e = d + c * ((1.0 - TAIL) * z + TAIL * (r @ w_prev)) + noise * rng.standard_normal(FRAME)
        yield k, r, z[:, None], e[:, None]
        w_prev = w
        if k >= idle:
            w = w - mu * (r.T @ e)


def run_estimator(gains: list[tuple[int, float]], frames: int, **kw):
    """Feed the loop to a fresh estimator at rho = 1: the frames at which it acted, with their
    estimates, and its last estimate (c, information)."""
    est = estimator()
    acted = []
    for k, r, z, e in closed_loop(gains, frames, **kw):
        c = est.update(r, z, e, rho=1.0)
        if c is not None:
            acted.append((k, c))
    return acted, est.last


def test_quiet_in_steady_state() -> None:
    # after the start-up (at frame 0, W = 0: a transient at the design gain, c = 1) the loop
    # only fluctuates with the noise: no fall, whatever the seed
    for seed in range(5):
        acted, _last = run_estimator([], 400, seed=seed)
        assert acted == [], seed


def test_measures_a_fall_from_the_reconvergence() -> None:
    for seed in range(5):
        acted, (c_last, info) = run_estimator([(200, 0.3)], 215, seed=seed)
        assert acted, f'seed {seed}: the fall should be measured'
        k, c = acted[0]
        assert 200 < k <= 205, seed  # within a few frames of the change
        # the first estimate, from the first frames of the re-convergence, under-reads the
        # fall (a step raised from it stays below the design's); the later ones approach it
        assert 0.25 < c < 0.6, (seed, c)
        assert c_last == pytest.approx(0.3, abs=0.12) and info > 10.0, seed


def test_a_rise_or_a_reversal_is_not_a_fall() -> None:
    # the loop then rings or diverges (that is the tracker's case); the estimate reads it, but
    # reports nothing, as c / rho is not in (0, ratio)
    for change in (3.0, -1.0, 0.8):
        acted, _last = run_estimator([(200, change)], 215, noise=0.01)
        assert acted == [], change


def test_the_closed_loop_bias_of_a_plain_fit_is_avoided() -> None:
    """While the loop only fluctuates, W follows the previous frames' noise, so a plain fit of
    dE on dZ reads c - 1/mu' rather than c; the instruments (older changes) do not."""
    est = estimator(memory=1e9)  # all frames: the bias, not the noise of a short memory
    d_e, d_z, prev = [], [], None
    for _k, r, z, e in closed_loop([], 3000, noise=0.2, loop_gain=0.5, seed=3):
        est.update(r, z, e, rho=1.0)
        amp = np.linalg.solve(r.T @ r, r.T @ np.hstack((e, z)))
        if prev is not None:
            d_e.append(amp[:, 0] - prev[:, 0])
            d_z.append(amp[:, 1] - prev[:, 1])
        prev = amp
    d_e, d_z = np.concatenate(d_e[50:]), np.concatenate(d_z[50:])
    plain = float(d_z @ d_e / (d_z @ d_z))
    c, _info = est.last
    assert abs(plain - 1.0) > 0.5  # biased
    assert c == pytest.approx(1.0, abs=0.35)


def test_needs_the_tracker() -> None:
    with pytest.raises(ValueError, match='gain_fall needs gain_track'):
        AdaptiveController(ControllerConfig(gain_fall=True), 2, 1, 1, 8)


def run_meter(gains: list[tuple[int, float]], frames: int, **kw) -> list[tuple[float | None, bool]]:
    """Feed the loop (20 idle frames first) to a level meter: per frame, (fall(), settling)."""
    meter = LoopGainMeter(reg=1e-9)
    out = []
    for _, r, z, e in closed_loop(gains, frames, idle=20, **kw):
        meter.update(r, z, e, idle=not np.any(z))
        out.append((meter.fall(), meter.settling))
    return out


def test_level_meter_sizes_a_fall_from_the_disturbance_at_w_zero() -> None:
    # W = 0 for 20 frames gives P; then g = <E - P, Z> / |Z|^2 per frame. The reference needs
    # 40 frames of control (settling); a fall to 0.3 reads 0.3 within a few frames, as the
    # plant's tail (TAIL of a frame's control in the next) has passed
    out = run_meter([(100, 0.3)], 130)
    assert out[20 + 38][1] and out[20 + 38][0] is None
    assert not out[20 + 40][1]
    before = [f for f, _ in out[61:100]]
    assert all(f is not None and abs(f - 1.0) < 0.05 for f in before), before
    after = out[105][0]
    assert after is not None and abs(after - 0.3) < 0.03, after


def test_level_meter_distrusts_a_changed_disturbance() -> None:
    # a change of the disturbance (another operating point) breaks E = P + g Z: the frames are
    # not trusted and the meter gives no reading, rather than a false fall
    out = run_meter([], 130, disturbance=(100, 1.5))
    assert out[99][0] is not None
    assert all(f is None for f, _ in out[100:]), out[100:]
