"""The paper's claims (Sec. 4.3) that hold here, and what the robust default adds (FIR benchmark).

1 s runs at N = 1 (the paper's per-sample algorithm), L = 32, mu_w = 0.01, a few seeds; the
10-seed figures are measured by bench/paper_benchmark.py.
"""

import numpy as np
import pytest

from avc_bringup.pipeline import RunConfig, run
from gear_plant_sim.fir_benchmark import P_EQ18, S_EQ18

HARMONIC_REF = {'harmonics': ((2, 0.5), (3, 0.3)), 'ref_noise_std': 0.1}


def attenuation(**kw) -> float:
    s = run(RunConfig(**kw), progress=False).summary()
    assert not s['diverged'], kw
    return s['attenuation_db']


@pytest.mark.parametrize('variance', [0.001, 0.01, 0.1])
def test_modified_converges_deeply_at_every_probe_variance(variance):
    # issue 2 acceptance: median >= 80 dB (0.001, 0.01), >= 60 dB (0.1) over 10 seeds
    assert attenuation(method='modified', probe_variance=variance, seed=1) > 150.0


def test_eriksson_residual_sits_at_its_probe_floor_and_modified_does_far_better():
    # Eriksson adapts W on e = d + S*y + S*v: its residual cannot go below the probe's own
    # contribution, so its attenuation is at most 10 log10(P_d / (sigma^2 ||S||^2)) (Eq. 16);
    # with the default mu_s its identification diverges, so it is shown where it is stable
    # (mu_s = 0.005).
    var = 0.1
    t = np.arange(10_000) / 1e4
    p_d = np.mean(np.convolve(np.sin(1000 * np.pi * t), P_EQ18)[:10_000] ** 2)
    floor = 10 * np.log10(p_d / (var * np.sum(S_EQ18 ** 2)))
    eriksson = attenuation(method='eriksson', probe_variance=var, mu_s=0.005, seed=0)
    assert abs(eriksson - floor) < 1.5, (eriksson, floor)
    assert attenuation(method='modified', probe_variance=var, seed=0) > eriksson + 100.0


def test_offline_preidentification_gives_fast_convergence():
    res = run(RunConfig(method='modified', probe_variance=0.001, preid_s=0.05, seed=2),
              progress=False)
    t20 = res.summary()['time_to_20db_s']
    assert t20 is not None and t20 <= 0.02


def test_harmonic_and_noisy_reference_close_to_fxlms_with_the_true_path():
    modified = attenuation(method='modified', probe_variance=0.01, seed=3, **HARMONIC_REF)
    true_s = attenuation(method='fxlms-true-s', seed=3, **HARMONIC_REF)
    assert modified > 20.0
    assert true_s - modified < 3.0


def test_the_papers_plain_algorithm_is_fragile_where_the_default_is_not():
    # Beyond the paper: without the identification gate and the watchdog, a W that starts
    # with > 90 degrees of phase error in S_hat at the tone runs into the actuator limit.
    cfgs = [RunConfig(method='modified-plain', probe_variance=0.001, seed=s) for s in (0, 2)]
    plain = [run(c, progress=False).summary()['attenuation_db'] for c in cfgs]
    assert min(a if a is not None else -np.inf for a in plain) < 0.0
