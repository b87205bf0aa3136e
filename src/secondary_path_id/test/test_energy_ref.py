"""OnlineIdentifier: the measured Eq. 19 reference (``energy_ref = 0``, ``energy_ref_factor``,
``energy_ref2``), in both forms (numba kernels, numpy).

Synthetic loop: a random FIR S (K x J x 5 taps), a unit probe injected through
``probe_source`` (so that the applied Eq. 19 gain is v' / (sigma unit)), and
e = S * v' + white noise computed frame by frame."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from avc_common import kernels
from secondary_path_id.identifier import IdentifierConfig, OnlineIdentifier

PRE = 200
SIGMA2 = 0.5
BASE = dict(taps=8, probe_variance=SIGMA2, preid_samples=PRE, energy_ref=0.0, gate=False,
            watchdog_factor=0.0, normalize_probe=False)
FORMS = [False, pytest.param(True, marks=pytest.mark.skipif(not kernels.ENABLED,
                                                           reason='numba kernels disabled'))]


@dataclasses.dataclass
class Run:
    ident: OnlineIdentifier
    e_w: np.ndarray  # (T, K)
    v: np.ndarray  # (T, J) applied probe
    unit: np.ndarray  # (T, J) unit probe source
    gains: list  # ident.gain after each frame
    steps: list  # ident.step_size before each frame
    s_hats: list  # S_hat after each frame
    starts: list  # first sample of each frame


def drive(cfg: IdentifierConfig, frames, fast: bool, j: int = 2, k: int = 2, seed: int = 3,
          source: bool = True, noise: float = 0.1) -> Run:
    rng = np.random.default_rng(seed)
    s_true = 0.5 * rng.standard_normal((k, j, 5))
    total = sum(frames)
    unit = rng.standard_normal((total, j))
    w = noise * rng.standard_normal((total, k))
    ident = OnlineIdentifier(cfg, j, k, probe_source=unit if source else None, fast=fast)
    hist = np.zeros((4, j))
    ew, vs, gains, steps, s_hats, starts = [], [], [], [], [], []
    a = 0
    for n in frames:
        starts.append(a)
        steps.append(ident.step_size)
        v = ident.probe(n).copy()
        full = np.concatenate((hist, v))
        e = np.stack([sum(np.convolve(full[:, jj], s_true[kk, jj])[4:4 + n] for jj in range(j))
                      for kk in range(k)], axis=1) + w[a:a + n]
        hist = full[-4:]
        out = ident.update(e, v, None)
        ew.append(out.e_w.copy())
        vs.append(v)
        gains.append(np.copy(ident.gain))
        s_hats.append(ident.s_hat.copy())
        a += n
    return Run(ident, np.concatenate(ew), np.concatenate(vs), unit, gains, steps, s_hats,
               starts)


@pytest.mark.parametrize('fast', FORMS)
@pytest.mark.parametrize('jk', [(1, 1), (2, 2), (2, 1)])
@pytest.mark.parametrize('factor', [1.0, 3.0])
def test_measured_reference_is_the_second_half_mean(fast, jk, factor) -> None:
    j, k = jk
    cfg = IdentifierConfig(**BASE, energy_ref_factor=factor)
    r = drive(cfg, [20] * 15, fast, j=j, k=k)
    want = factor * np.mean(r.e_w[PRE // 2:PRE] ** 2)
    assert r.ident.energy_ref2 == pytest.approx(want, rel=1e-12)
    # the running mean over the second half's frames so far (1 before the first)
    r_short = drive(cfg, [20] * 9, fast, j=j, k=k)
    assert r_short.ident.energy_ref2 == pytest.approx(
        factor * np.mean(r_short.e_w[PRE // 2:180] ** 2), rel=1e-12)
    assert drive(cfg, [20] * 5, fast, j=j, k=k).ident.energy_ref2 == 1.0


@pytest.mark.parametrize('fast', FORMS)
def test_measured_reference_uses_the_frames_wholly_inside_the_second_half(fast) -> None:
    """Frames of 30 (PRE = 200): the second half [100, 200) holds [120, 150), [150, 180)
    wholly; [90, 120) starts before it and [180, 210) ends after the pre-identification."""
    cfg = IdentifierConfig(**BASE)
    r = drive(cfg, [30] * 10, fast)
    assert r.ident.energy_ref2 == pytest.approx(np.mean(r.e_w[120:180] ** 2), rel=1e-12)


def test_measured_reference_decentralised() -> None:
    """Decentralised: one e_ref^2 (the mean over every sensor), gain_k = mean e_w,k^2 / it."""
    cfg = IdentifierConfig(**BASE, decentralized=True, energy_ref_factor=2.0, gain_max=1e6)
    for fast in (False, True) if kernels.ENABLED else (False,):
        r = drive(cfg, [20] * 12, fast)
        ref2 = 2.0 * np.mean(r.e_w[PRE // 2:PRE] ** 2)
        assert r.ident.energy_ref2 == pytest.approx(ref2, rel=1e-12)
        np.testing.assert_allclose(r.gains[9], np.mean(r.e_w[180:200] ** 2, axis=0) / ref2,
                                   rtol=1e-12)


@pytest.mark.parametrize('fast', FORMS)
@pytest.mark.parametrize('gain_max', [1.0, 0.05])
def test_first_control_gain(fast, gain_max) -> None:
    """The Eq. 19 gain of the first control frame: mean e_w^2 of the last pre-identification
    frame / energy_ref2, clipped to gain_max; the probe of that frame is sigma g unit."""
    cfg = IdentifierConfig(**BASE, energy_ref_factor=3.0, gain_max=gain_max)
    r = drive(cfg, [20] * 12, fast)
    g = min(np.mean(r.e_w[180:200] ** 2) / r.ident.energy_ref2, gain_max)
    assert 0.1 < np.mean(r.e_w[180:200] ** 2) / r.ident.energy_ref2 < 1.0  # a real ratio
    assert float(r.gains[9]) == pytest.approx(g, rel=1e-12)
    np.testing.assert_allclose(r.v[200:220], np.sqrt(SIGMA2) * g * r.unit[200:220], rtol=1e-12)
    # the constant probe before
    np.testing.assert_allclose(r.v[:200], np.sqrt(SIGMA2) * r.unit[:200], rtol=1e-15)
    # and the following frames: each the previous frame's mean e_w^2 / energy_ref2
    for f in range(10, 12):
        a = r.starts[f]
        g_f = min(np.mean(r.e_w[a - 20:a] ** 2) / r.ident.energy_ref2, gain_max)
        np.testing.assert_allclose(r.v[a:a + 20], np.sqrt(SIGMA2) * g_f * r.unit[a:a + 20],
                                   rtol=1e-12)


def test_first_control_samples_of_a_straddling_frame_use_the_measured_reference() -> None:
    """PRE = 210, frames of 20: [200, 220) straddles the end; the reference is measured over
    [120, 200) (known before that frame); its control samples [210, 220) should get
    mean e_w^2([180, 200)) / energy_ref2, not mean e_w^2([180, 200)) / 1."""
    cfg = IdentifierConfig(**{**BASE, 'preid_samples': 210}, gain_max=10.0)
    r = drive(cfg, [20] * 15, False)
    assert r.ident.energy_ref2 == pytest.approx(np.mean(r.e_w[120:200] ** 2), rel=1e-12)
    applied = r.v[210:220] / (np.sqrt(SIGMA2) * r.unit[210:220])
    want = np.mean(r.e_w[180:200] ** 2) / r.ident.energy_ref2
    np.testing.assert_allclose(applied, want, rtol=1e-9)


FRAMES = [7, 13, 20, 50, 1, 33, 60, 20, 40, 3, 97, 20, 30]  # crosses 100 and 200 mid-frame


@pytest.mark.skipif(not kernels.ENABLED, reason='numba kernels disabled')
@pytest.mark.parametrize('opts', [
    {},
    {'energy_ref_factor': 3.0},
    {'energy_ref_factor': 6.0, 'gain_max': 0.2, 'gain_min': 0.01, 'leak_s': 1e-4},
    {'normalize_probe': True, 'gate': True, 'watchdog_factor': 2.0, 'gate_ratio': 1e6},
    {'decentralized': True},
], ids=['defaults', 'factor', 'clipped, leaky', 'gate, normalised', 'decentralised'])
@pytest.mark.parametrize('source', [True, False])
def test_fast_equals_numpy(opts, source) -> None:
    cfg = IdentifierConfig(**{**BASE, **opts})
    a = drive(cfg, FRAMES, True, source=source)
    b = drive(cfg, FRAMES, False, source=source)
    assert sum(FRAMES) > PRE
    np.testing.assert_allclose(a.e_w, b.e_w, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(a.v, b.v, rtol=1e-10, atol=1e-14)
    for sa, sb in zip(a.s_hats, b.s_hats, strict=True):
        np.testing.assert_allclose(sa, sb, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.array(a.gains, dtype=float), np.array(b.gains, dtype=float),
                               rtol=1e-10, atol=0)
    assert a.ident.energy_ref2 == pytest.approx(b.ident.energy_ref2, rel=1e-10)
    assert a.steps == b.steps


def test_energy_ref_zero_needs_a_pre_identification() -> None:
    with pytest.raises(ValueError, match='pre-identification'):
        OnlineIdentifier(IdentifierConfig(energy_ref=0.0), 2, 2)
    with pytest.raises(ValueError):
        OnlineIdentifier(IdentifierConfig(energy_ref=-1.0, preid_samples=10), 2, 2)
    with pytest.raises(ValueError):
        OnlineIdentifier(IdentifierConfig(energy_ref=0.0, preid_samples=10,
                                          energy_ref_factor=0.0), 2, 2)
    # a given energy_ref is used as is (squared), with or without pre-identification
    assert OnlineIdentifier(IdentifierConfig(energy_ref=3.0), 2, 2).energy_ref2 == 9.0
    r = drive(IdentifierConfig(**{**BASE, 'energy_ref': 2.0}), [20] * 12, False)
    assert r.ident.energy_ref2 == 4.0
    assert float(r.gains[9]) == pytest.approx(min(np.mean(r.e_w[180:200] ** 2) / 4.0, 1.0))
