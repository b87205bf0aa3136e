"""OnlineIdentifier: the annealed pre-identification (``preid_anneal``), in both forms.

The step is mu_s until n1 = preid_anneal L_s / mu_s samples, then mu_s n1 / m (m the samples
identified at the end of the frame), and mu_s again from the start of control. On random FIR
paths with white measurement noise the annealed estimate is closer to S than the constant
step's, whose misadjustment does not fall with time (docs/ALGORITHM.md, "Annealed
pre-identification")."""

from __future__ import annotations

import numpy as np
import pytest

from avc_common import kernels
from avc_common.fir import TapDelayLine, fir_apply
from secondary_path_id.identifier import IdentifierConfig, OnlineIdentifier, delta_s_db

FORMS = [False, pytest.param(True, marks=pytest.mark.skipif(not kernels.ENABLED,
                                                           reason='numba kernels disabled'))]
TAPS = 16


def _config(anneal: float, pre: int, mu_s: float = 0.2) -> IdentifierConfig:
    return IdentifierConfig(taps=TAPS, mu_s=mu_s, probe_variance=1.0, probe='constant',
                            preid_samples=pre, preid_anneal=anneal, gate=False,
                            watchdog_factor=0.0, normalize_probe=False, seed=5)


def _identify(cfg: IdentifierConfig, s_true: np.ndarray, noise: float, frame: int, total: int,
              fast: bool, seed: int) -> tuple[OnlineIdentifier, list[float]]:
    """Identify s_true (K, J, L) from e = S * v + white noise; the step of every frame."""
    k, j, _ = s_true.shape
    rng = np.random.default_rng(1000 + seed)  # not the probe's stream (PCG64(cfg.seed))
    ident = OnlineIdentifier(cfg, j, k, fast=fast)
    line = TapDelayLine(j, s_true.shape[-1])
    steps = []
    for _ in range(total // frame):
        v = ident.probe(frame).copy()
        e = fir_apply(line.push(v), s_true) + noise * rng.standard_normal((frame, k))
        steps.append(cfg.mu_s if ident.samples >= cfg.preid_samples else
                     ident.mu_s_now(frame))
        ident.update(e, v, None)
    return ident, steps


def test_the_step_is_constant_then_falls_as_n1_over_n_then_returns_for_control() -> None:
    cfg = _config(anneal=2.0, pre=2000)  # n1 = 2 * 16 / 0.2 = 160 samples
    ident = OnlineIdentifier(cfg, 1, 1, fast=False)
    seen = []
    for _ in range(30):
        seen.append((ident.samples + 100, ident.mu_s_now(100)))
        ident.update(np.zeros((100, 1)), ident.probe(100).copy(), None)
    for m, mu in seen:
        want = 0.2 if m <= 160 or m > 2000 else 0.2 * 160 / m
        assert mu == pytest.approx(want, rel=1e-12), m
    assert ident.step_size == pytest.approx(0.2 / TAPS)  # control: mu_s / (L sigma^2) again
    plain = OnlineIdentifier(_config(anneal=0.0, pre=2000), 1, 1, fast=False)
    assert plain.mu_s_now(100) == 0.2


@pytest.mark.parametrize('fast', FORMS)
def test_the_annealed_estimate_beats_the_constant_step_on_random_paths(fast: bool) -> None:
    """12 random 2 x 2 paths (decaying taps, random gain), SNR of the probe response 0 dB: the
    constant step stays at its misadjustment, the annealed one falls well below it."""
    rng = np.random.default_rng(20261224)
    gains = []
    for draw in range(12):
        decay = np.exp(-np.arange(TAPS) / rng.uniform(2.0, 6.0))
        s = rng.standard_normal((2, 2, TAPS)) * decay * rng.uniform(0.2, 3.0)
        noise = float(np.sqrt(np.sum(s ** 2) / 2))  # the probe response's rms per sensor
        pre = 20_000
        results = []
        for anneal in (0.0, 3.0):
            ident, _ = _identify(_config(anneal, pre), s, noise, 100, pre, fast, seed=draw)
            results.append(delta_s_db(s, ident.s_hat))
        gains.append(results[0] - results[1])
        assert results[1] < results[0] - 6.0, (draw, results)
    assert np.median(gains) > 10.0, gains


@pytest.mark.skipif(not kernels.ENABLED, reason='numba kernels disabled')
def test_both_forms_anneal_alike() -> None:
    rng = np.random.default_rng(7)
    s = 0.5 * rng.standard_normal((2, 2, TAPS))
    cfg = _config(3.0, 3000)
    a, steps_a = _identify(cfg, s, 0.3, 150, 4500, False, seed=1)
    b, steps_b = _identify(cfg, s, 0.3, 150, 4500, True, seed=1)
    np.testing.assert_allclose(steps_a, steps_b, rtol=1e-15)
    np.testing.assert_allclose(a.s_hat, b.s_hat, rtol=1e-9, atol=1e-12)
