"""FIR-benchmark runs and their figures, shared by bench/fir_robustness_scan.py and
bench/robustness.py (a module, not a script).

A job is ``(scenario, method, sigma^2, seed, frame, controller overrides, identifier
overrides)``, the overrides as sorted item tuples (picklable, hashable); :func:`run_job` runs it
through the in-process pipeline (``avc_bringup.pipeline``) and keeps the controller core, so
that the gate and watchdog state can be read after the run.

Figures of one run (:func:`run_figures`, :func:`change_figures`):

* diverged: non-finite e or |e| > 1000 max|d| (``avc_bringup.metrics.diverged``, the pipeline
  stops such a run early); stuck: |u| at the 200 N force limit in the metric tail; failed:
  either;
* attenuation over the metric tail: the last 20 %, the last 0.5 s of the 2 s change scenarios;
* attenuation in dB is 10 log10(P_d / P_e): positive = reduced (avc_bringup.metrics);
* time to 20 dB: the end of the first 10 ms sliding window at 20 dB, from the start of
  control;
* before / after a change: attenuation over the ``before_s`` (0.2 s) before the change, and over
  the last 0.5 s;
* re-convergence time (:func:`reconverge_s`): from the change to the end of the first 10 ms
  window (windows starting at the change or later) from which every later window of the run has
  an attenuation of at least ``level_db`` (20 dB); 0 if every window after the change has it,
  None if the last one still has not.
"""

from __future__ import annotations

import os
import pathlib
import sys
from collections.abc import Callable, Iterable, Sequence
from multiprocessing import Pool
from typing import Any, TypeVar

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
ROOT = pathlib.Path(__file__).resolve().parents[1]
for _pkg in ('avc_common', 'anc_controller', 'secondary_path_id', 'gear_plant_sim',
             'actuator_driver', 'avc_bringup'):
    _path = str(ROOT / 'src' / _pkg)
    if _path not in sys.path:
        sys.path.insert(0, _path)

import numpy as np  # noqa: E402

from anc_controller.fxlms import AdaptiveController  # noqa: E402
from avc_bringup import metrics  # noqa: E402
from avc_bringup import pipeline as pl  # noqa: E402
from avc_bringup.pipeline import RunConfig, RunResult  # noqa: E402

SCENARIOS: dict[str, dict[str, Any]] = {
    'base': {},
    'preid': {'preid_s': 0.05},
    'harmonics': {'harmonics': ((2, 0.5), (3, 0.3)), 'ref_noise_std': 0.1},
    'sign-flip': {'duration_s': 2.0, 'change_at_s': 1.0, 'change': 'sign-flip'},
    'delay6': {'duration_s': 2.0, 'change_at_s': 1.0, 'change': 'delay6'},
    'gain0.3': {'duration_s': 2.0, 'change_at_s': 1.0, 'change': 'gain0.3'},
    'gain3': {'duration_s': 2.0, 'change_at_s': 1.0, 'change': 'gain3'},
}
#: Scenarios with a secondary-path change (1 s into a 2 s run).
CHANGE_SCENARIOS = tuple(name for name, sc in SCENARIOS.items() if 'change_at_s' in sc)
#: Metric tail (fraction of the control phase): the last 0.5 s of 2 for the change scenarios.
TAIL = {name: 0.25 for name in CHANGE_SCENARIOS}
DEFAULT_TAIL = 0.2
FORCE_LIMIT = 200.0
METHODS = ('modified', 'modified-plain', 'eriksson', 'fxlms-true-s')

Job = tuple[str, str, float, int, int, tuple[tuple[str, Any], ...], tuple[tuple[str, Any], ...]]
T = TypeVar('T')
R = TypeVar('R')


def make_jobs(scenarios: Sequence[str], methods: Sequence[str], variances: Sequence[float],
              seeds: Iterable[int], frame: int, ctl: dict[str, Any] | None = None,
              ident: dict[str, Any] | None = None) -> list[Job]:
    """Every (scenario, method, sigma^2, seed); 'fxlms-true-s' (no probe) at the first sigma^2."""
    c = tuple(sorted((ctl or {}).items()))
    i = tuple(sorted((ident or {}).items()))
    seeds = list(seeds)
    return [(sc, m, v, s, frame, c, i) for sc in scenarios for m in methods
            for v in method_variances(m, variances) for s in seeds]


def method_variances(method: str, variances: Sequence[float]) -> Sequence[float]:
    """The probe variances a method is run at (the true-S FxLMS has no probe: one)."""
    return variances[:1] if method == 'fxlms-true-s' else variances


def run_job(job: Job) -> tuple[RunConfig, RunResult, AdaptiveController]:
    """Run one job; return its configuration, result and controller core."""
    scenario, method, var, seed, frame, ctl, ident = job
    cfg = RunConfig(method=method, probe_variance=var, seed=seed, frame=frame,
                    controller_options=dict(ctl), identifier_options=dict(ident),
                    **SCENARIOS[scenario])
    holder: dict[str, pl.Cores] = {}
    orig = pl.build_cores

    def spy(*args: Any, **kwargs: Any) -> pl.Cores:
        cores = orig(*args, **kwargs)
        holder['c'] = cores
        return cores

    pl.build_cores = spy  # run() looks build_cores up in the module at call time
    try:
        res = pl.run(cfg, progress=False)
    finally:
        pl.build_cores = orig
    return cfg, res, holder['c'].controller


def run_figures(scenario: str, cfg: RunConfig, res: RunResult,
                ctl_core: AdaptiveController) -> dict[str, Any]:
    """The per-run figures of the robustness scan (module docstring)."""
    tail = TAIL.get(scenario, DEFAULT_TAIL)
    ok = not res.diverged
    n_tail = round(len(res.u) * (1 - tail))
    stuck = bool(ok and np.max(np.abs(res.u[n_tail:]), initial=0.0) >= 0.999 * FORCE_LIMIT)
    opened = [(s - cfg.preid_samples) / cfg.fs for s in ctl_core.gate_opened_at]
    return {'scenario': scenario, 'method': cfg.method, 'variance': cfg.probe_variance,
            'seed': cfg.seed,
            'attenuation_db': metrics.attenuation_db(res.e, res.d, tail=tail) if ok else None,
            'diverged': res.diverged, 'stuck_at_clip': stuck, 'failed': bool(res.diverged or stuck),
            'time_to_20db_s': metrics.time_to_db(res.e, res.d, res.fs) if ok else None,
            'gate_opened_s': opened, 'watchdog_resets': int(ctl_core.resets),
            'wall_s': res.wall_time_s}


def window_attenuation_db(e: np.ndarray, d: np.ndarray, start: int, stop: int) -> float | None:
    """Attenuation 10 log10(sum d^2 / sum e^2) over samples start .. stop - 1 [dB]; None if
    undefined (no samples, e or d zero, or a non-finite value)."""
    pe = float(np.sum(np.square(e[start:stop])))
    pd = float(np.sum(np.square(d[start:stop])))
    if stop <= start or not (pd > 0 and np.isfinite(pe) and np.isfinite(pd)):
        return None
    return float('inf') if pe == 0 else metrics.to_db(pd / pe)


def reconverge_s(e: np.ndarray, d: np.ndarray, fs: float, start: int, level_db: float = 20.0,
                 window_s: float = 0.01) -> float | None:
    """Time [s] from sample ``start`` (the change) to re-convergence (module docstring).

    :return: the end of the first ``window_s`` window from which every later window has at
        least ``level_db`` of attenuation; 0.0 if all after ``start`` have; None if the last
        one has not.
    """
    window = max(1, round(window_s * fs))
    if len(e) - start < window:
        return None
    att = metrics.sliding_attenuation_db(e[start:], d[start:], window)
    bad = np.flatnonzero(~(att >= level_db))  # NaN (d = 0 or non-finite e) counts as short
    if len(bad) == 0:
        return 0.0
    if bad[-1] == len(att) - 1:
        return None
    return float((bad[-1] + 1 + window) / fs)


def change_figures(scenario: str, cfg: RunConfig, res: RunResult, before_s: float = 0.2,
                   level_db: float = 20.0, gate_opened_s: Sequence[float] = ()
                   ) -> dict[str, Any]:
    """Before / after / re-convergence figures of a run with a change (module docstring).

    :param gate_opened_s: gate opening times [s from the start of control] (run_figures).
    """
    out: dict[str, Any] = {'attenuation_before_db': None, 'attenuation_after_db': None,
                           'reconverge_s': None, 'gate_reopened_s': None}
    if cfg.change_at_s is None:
        return out
    c = round(cfg.change_at_s * cfg.fs)
    if recorded_samples(res) >= c and not metrics.diverged(res.e[:c], res.d[:c]):
        out['attenuation_before_db'] = window_attenuation_db(res.e, res.d,
                                                             c - round(before_s * cfg.fs), c)
    if res.diverged:
        return out
    reopened = [t - cfg.change_at_s for t in gate_opened_s if t > cfg.change_at_s]
    out.update(attenuation_after_db=metrics.attenuation_db(
                   res.e, res.d, tail=TAIL.get(scenario, DEFAULT_TAIL)),
               reconverge_s=reconverge_s(res.e, res.d, cfg.fs, c, level_db),
               gate_reopened_s=reopened[0] if reopened else None)
    return out


def recorded_samples(res: RunResult) -> int:
    """Samples the run recorded: all of them, or up to where the pipeline stopped a diverged
    run (the rest of e and d is left zero)."""
    if not res.diverged:
        return len(res.e)
    live = np.flatnonzero(np.any(res.d != 0, axis=1))
    return int(live[-1]) + 1 if len(live) else 0


def map_jobs(fn: Callable[[T], R], jobs: Sequence[T], workers: int = 2) -> list[R]:
    """``[fn(j) for j in jobs]``, on ``workers`` processes when more than one."""
    if workers > 1 and len(jobs) > 1:
        with Pool(min(workers, len(jobs))) as pool:
            return pool.map(fn, jobs, chunksize=1)
    return [fn(j) for j in jobs]


def median_worst(values: Iterable[float | None], larger_is_worse: bool = True
                 ) -> tuple[float | None, float | None]:
    """(median, worst) of values with None counted as the worst possible (a failed run is the
    worst one): times, larger is worse; attenuation in dB (``larger_is_worse=False``), smaller
    is worse; (None, None) for no values."""
    bad = np.inf if larger_is_worse else -np.inf
    vals = [bad if v is None else float(v) for v in values]
    if not vals:
        return None, None
    worst = np.max(vals) if larger_is_worse else np.min(vals)
    return float(np.median(vals)), float(worst)
