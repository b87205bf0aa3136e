"""The figures of bench/robustness.py (issue 7) on synthetic signals, and its in-process fault
rows: attenuation before / after a change, the re-convergence time, the watchdog model."""

from __future__ import annotations

import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'bench'))

import fir_runs
import robustness

FS = 1000.0


def synthetic(e_after: np.ndarray, diverged: bool = False) -> tuple[SimpleNamespace, ...]:
    """2 s at 1 kHz, d = 1, e = 1e-3 (60 dB of attenuation) before the change at 1 s, then
    ``e_after``."""
    d = np.ones((2000, 1))
    e = np.concatenate((np.full(1000, 1e-3), e_after))[:, None]
    cfg = SimpleNamespace(change_at_s=1.0, fs=FS)
    return cfg, SimpleNamespace(e=e, d=d, diverged=diverged)


def test_before_after_and_reconvergence_of_a_change() -> None:
    after = np.full(1000, 1e-3)
    after[:150] = 1.0  # 0 dB for 0.15 s after the change
    after[400:403] = 1.0  # a relapse at 0.4 s: re-converged only after it
    cfg, res = synthetic(after)
    fig = fir_runs.change_figures('sign-flip', cfg, res, gate_opened_s=(0.04, 1.2))
    assert fig['attenuation_before_db'] == pytest.approx(60.0)
    assert fig['attenuation_after_db'] == pytest.approx(60.0)  # the last 0.5 s
    # the end of the first 10 ms window after the last one short of 20 dB
    assert 0.403 < fig['reconverge_s'] <= 0.413
    assert fig['gate_reopened_s'] == pytest.approx(0.2)
    res.e[1400:1403] = 1e-3
    assert 0.150 < fir_runs.reconverge_s(res.e, res.d, FS, 1000) <= 0.160


def test_reconvergence_never_and_undisturbed() -> None:
    _cfg, res = synthetic(np.full(1000, 1e-3))
    assert fir_runs.reconverge_s(res.e, res.d, FS, 1000) == 0.0
    res.e[-1] = 1.0
    assert fir_runs.reconverge_s(res.e, res.d, FS, 1000) is None


def test_a_diverged_run_keeps_its_before_figure_only() -> None:
    after = np.full(1000, 1e6)
    after[200:] = 0.0  # the pipeline stopped the run at 1.2 s: e, d zero from there
    cfg, res = synthetic(after, diverged=True)
    res.d[1200:] = 0.0
    fig = fir_runs.change_figures('sign-flip', cfg, res)
    assert fig['attenuation_before_db'] == pytest.approx(60.0)
    assert fig['attenuation_after_db'] is None and fig['reconverge_s'] is None
    # attenuation: smaller is worse, a failed run the worst; times: larger is worse
    assert fir_runs.median_worst([50.0, None, 70.0], False) == (50.0, -np.inf)
    assert fir_runs.median_worst([0.1, None, 0.3]) == (0.3, np.inf)


def test_fault_rows() -> None:
    from avc_bringup.launcher import HARDWARE_WATCHDOG_S

    rows = {f.__name__: f() for f in robustness.FAULTS}
    malformed = rows['fault_malformed_frames']
    assert sum(malformed['detail']['refused'].values()) == 10
    assert malformed['messages_lost'] == 0 and 'joined in order' in malformed['outcome']
    # the bound test/test_hardware_loopback.py checks on the real graph
    n_fs = robustness.FAULT_N / robustness.FAULT_FS
    for name in ('fault_controller_dead', 'fault_control_outage'):
        t = rows[name]['time_to_safe_drive_s']
        assert t is not None and t <= HARDWARE_WATCHDOG_S + 0.05 + 3 * n_fs, (name, t)
    assert rows['fault_estop']['time_to_safe_drive_s'] == n_fs
