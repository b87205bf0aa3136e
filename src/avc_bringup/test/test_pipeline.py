"""The block cores against the per-sample reference form, multichannel and determinism checks."""

import dataclasses

import numpy as np
import pytest
from scipy.signal import lfilter

from avc_bringup.pipeline import RunConfig, run
from avc_bringup.reference_loop import loop_params_of, run_loop
from gear_plant_sim.fir_benchmark import P_EQ18, S_EQ18

FS = 10_000.0


def injected_signals(samples: int, seed: int):
    t = np.arange(samples) / FS
    x = np.sin(2 * np.pi * 500 * t)[:, None]
    d = lfilter(P_EQ18, 1.0, x[:, 0])[:, None]
    probe = np.random.default_rng(seed).standard_normal((samples, 1))
    return x, d, probe


# Eriksson with the default mu_s runs away on this plant (its S_hat update sees all of d + S*y),
# and rounding differences then grow chaotically: compare it where it is stable.
EQUALITY_CASES = [
    ('modified', {}, 1500),
    ('modified', {'controller_options': {'watchdog_factor': 0.9}}, 3000),  # many resets
    ('modified-plain', {}, 1500),
    ('eriksson', {'mu_s': 0.005, 'probe_variance': 0.1}, 1500),
    ('fxlms-true-s', {}, 1500),
]


@pytest.mark.parametrize(('method', 'options', 'samples'), EQUALITY_CASES)
def test_block_cores_at_n1_equal_the_per_sample_algorithm(method, options, samples):
    cfg = RunConfig(method=method, frame=1, duration_s=samples / FS,
                    **{'probe_variance': 0.01, **options})
    x, d, probe = injected_signals(samples, 4)
    res = run(cfg, reference=x, disturbance=d, probe_source=probe, progress=False)
    s_true = S_EQ18.reshape(1, 1, -1)
    s_fixed = np.zeros((1, 1, cfg.taps))
    s_fixed[..., :5] = s_true
    ref = run_loop(loop_params_of(cfg), x, d, s_true, probe, s_fixed=s_fixed)
    scale = np.max(np.abs(d))
    np.testing.assert_allclose(res.e, ref['e'], rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(res.y, ref['y'], rtol=0, atol=1e-9 * scale)
    if method != 'fxlms-true-s':  # there the identifier is idle; the loop holds the fixed S
        np.testing.assert_allclose(res.s_hat, ref['s_hat'], rtol=0, atol=1e-9)


def test_same_seed_same_numbers_and_seed_matters():
    cfg = RunConfig(method='modified', duration_s=0.05, frame=10, probe_variance=0.01, seed=3)
    a, b = run(cfg, progress=False), run(cfg, progress=False)
    np.testing.assert_array_equal(a.e, b.e)
    c = run(dataclasses.replace(cfg, seed=4), progress=False)
    assert not np.array_equal(a.e, c.e)


def decoupled(scale: float) -> dict:
    p = np.zeros((2, 2, 10))
    s = np.zeros((2, 2, 5))
    p[0, 0], p[1, 1] = P_EQ18, scale * P_EQ18
    s[0, 0], s[1, 1] = S_EQ18, scale * S_EQ18
    return {'primary': p, 'secondary': s}


@pytest.mark.parametrize('method', ['fxlms-true-s', 'modified'])
def test_decoupled_2x2x2_equals_two_siso_runs(method):
    samples = 1000
    rng = np.random.default_rng(8)
    t = np.arange(samples) / FS
    x = np.stack((np.sin(2 * np.pi * 500 * t), np.sin(2 * np.pi * 730 * t + 0.3)), axis=1)
    probe = rng.standard_normal((samples, 2))
    base = RunConfig(method=method, frame=10, duration_s=samples / FS, probe_variance=0.01,
                     decentralized=True)
    mimo = run(dataclasses.replace(base, plant_options=decoupled(0.5)), reference=x,
               probe_source=probe, progress=False)
    for ch, scale in ((0, 1.0), (1, 0.5)):
        opts = {'primary': scale * P_EQ18.reshape(1, 1, -1),
                'secondary': scale * S_EQ18.reshape(1, 1, -1)}
        siso = run(dataclasses.replace(base, plant_options=opts), reference=x[:, ch:ch + 1],
                   probe_source=probe[:, ch:ch + 1], progress=False)
        np.testing.assert_allclose(mimo.e[:, ch], siso.e[:, 0], rtol=0, atol=1e-12)


def test_coupled_2x2x2_converges():
    p = np.stack([np.stack([P_EQ18, 0.3 * P_EQ18]), np.stack([0.2 * P_EQ18, P_EQ18])])
    s = np.stack([np.stack([S_EQ18, 0.4 * S_EQ18]), np.stack([0.3 * S_EQ18, S_EQ18])])
    cfg = RunConfig(method='fxlms-true-s', frame=10, duration_s=0.5,
                    plant_options={'primary': p, 'secondary': s})
    res = run(cfg, progress=False)
    assert res.e.shape == (5000, 2)
    assert res.summary()['attenuation_db'] > 40.0
