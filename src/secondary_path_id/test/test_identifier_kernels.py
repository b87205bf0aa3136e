"""The identifier's compiled form (avc_common.kernels) against its numpy form."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from avc_common import kernels
from secondary_path_id.identifier import IdentifierConfig, OnlineIdentifier

pytestmark = pytest.mark.skipif(not kernels.ENABLED, reason='numba kernels disabled')

FRAMES = (1, 1, 3, 7, 32, 100, 1, 5, 64, 2)  # changing frame lengths (the lines are resized)


def drive(cfg: IdentifierConfig, fast: bool, j: int = 2, k: int = 2, rounds: int = 6,
          source: bool = False):
    """Run one identifier on a fixed synthetic sequence; return its outputs and itself."""
    rng = np.random.default_rng(1)
    s_true = rng.standard_normal((k, j, 6)) * 0.5
    total = rounds * sum(FRAMES)
    probe = rng.standard_normal((total, j)) if source else None
    ident = OnlineIdentifier(dataclasses.replace(cfg), j, k, probe_source=probe, fast=fast)
    hist = np.zeros((5, j))
    outs = []
    for _ in range(rounds):
        for n in FRAMES:
            v = ident.probe(n)
            full = np.concatenate((hist, v))
            e = np.stack([sum(np.convolve(full[:, jj], s_true[kk, jj])[5:5 + n]
                              for jj in range(j)) for kk in range(k)], axis=1)
            e = e + 0.02 * rng.standard_normal((n, k))
            hist = full[-5:]
            q = 0.01 * rng.standard_normal((n, k))
            out = ident.update(e, v, q)
            outs.append(np.concatenate((v.ravel(), out.e_w.ravel(), out.e_s.ravel())))
    return np.concatenate(outs), ident


CASES = {
    'default': {},
    'gate opens, watchdog fires': {'probe': 'constant', 'gate_ratio': 1e6,
                                   'watchdog_factor': 0.9, 'gate_tau': 5},
    'energy probe, gate opens': {'gate_ratio': 1e6, 'watchdog_factor': 0.9, 'gain_min': 0.5},
    'no gate, leaky, no q': {'gate': False, 'leak_s': 0.001, 'use_q': False},
    'constant probe, not normalised': {'probe': 'constant', 'normalize_probe': False},
    'probe off after pre-identification': {'probe': 'off', 'preid_samples': 150},
    'energy probe after pre-identification': {'preid_samples': 150, 'gain_min': 0.1},
    'decentralised': {'decentralized': True, 'gate_ratio': 1e6, 'watchdog_factor': 0.95,
                      'gate_tau': 3, 'gain_min': 0.5},
}


@pytest.mark.parametrize('name', CASES)
@pytest.mark.parametrize('source', [False, True])
def test_kernels_equal_the_numpy_form(name, source):
    cfg = IdentifierConfig(probe_variance=0.01, **CASES[name])
    fast_out, fast = drive(cfg, True, source=source)
    ref_out, ref = drive(cfg, False, source=source)
    np.testing.assert_allclose(fast_out, ref_out, rtol=0, atol=1e-10 * np.abs(ref_out).max())
    np.testing.assert_allclose(fast.s_hat, ref.s_hat, rtol=0, atol=1e-10)
    np.testing.assert_allclose(fast.gain, ref.gain, rtol=1e-10, atol=0)
    assert fast.supervisor.resets == ref.supervisor.resets
    assert fast.supervisor.opened_at == ref.supervisor.opened_at


@pytest.mark.parametrize('name', ['gate opens, watchdog fires', 'energy probe, gate opens',
                                  'decentralised'])
def test_gate_cases_exercise_the_supervisor(name):
    _, ident = drive(IdentifierConfig(probe_variance=0.01, **CASES[name]), True)
    assert ident.supervisor.opened_at and ident.supervisor.resets > 0


def test_injected_probe_source_is_not_modified():
    src = np.random.default_rng(0).standard_normal((50, 2))
    keep = src.copy()
    ident = OnlineIdentifier(IdentifierConfig(), 2, 2, probe_source=src)
    for _ in range(5):
        v = ident.probe(10)
        ident.update(np.zeros((10, 2)), v, np.zeros((10, 2)))
    np.testing.assert_array_equal(src, keep)


def test_shape_errors():
    ident = OnlineIdentifier(IdentifierConfig(), 2, 2)
    with pytest.raises(ValueError):
        ident.update(np.zeros((3, 2)), np.zeros((3, 1)), np.zeros((3, 2)))


def test_fast_output_is_the_frozen_dataclass() -> None:
    """update()'s output, built without the dataclass __init__, is a normal IdentifierOutput;
    the supervisor's flags stay views of the kernel's flag array."""
    from secondary_path_id.identifier import IdentifierOutput
    ident = OnlineIdentifier(IdentifierConfig(taps=8), 2, 2)
    v = ident.probe(3)
    out = ident.update(np.ones((3, 2)), v, np.zeros((3, 2)))
    assert type(out) is IdentifierOutput and out.e_w.shape == out.e_s.shape == (3, 2)
    assert dataclasses.asdict(out).keys() == {'e_w', 'e_s'}
    with pytest.raises(dataclasses.FrozenInstanceError):
        out.e_w = out.e_s
    sup = ident.supervisor
    for row, flag in zip(sup._flags, (sup.open, sup.fired, sup.started), strict=True):
        assert np.shares_memory(row, flag)
