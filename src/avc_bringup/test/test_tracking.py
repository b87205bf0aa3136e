"""Tracking abrupt secondary-path changes (issue 7): the default modified FxLMS re-identifies
and re-converges where the paper's plain algorithm fails (FIR benchmark, change at 1 s of 2 s).
bench/fir_robustness_scan.py runs the same over 10 seeds and at N = 1."""

from __future__ import annotations

import numpy as np
import pytest

from avc_bringup import metrics
from avc_bringup.pipeline import RunConfig, run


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
    assert att is not None and att <= -40.0, att


def test_plain_algorithm_fails_where_the_default_tracks() -> None:
    att = tail_attenuation('modified-plain', 'sign-flip', 0.01)
    assert att is None or att > 0.0
