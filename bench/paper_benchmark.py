"""Reproduce the paper's Sec. 4.3 benchmark (Figs. 14, 16, 17) and measure the cores' speed.

(The speed table comes from bench/core_speed.py, which also runs on its own.)

    ./avc python bench/paper_benchmark.py [--seeds 10] [--out bench/out] [--skip-speed]

Writes PNG plots (fig14_mu_w.png, fig16_variance.png, fig17_s_hat.png), prints the tables and
writes paper_benchmark.json into --out. All runs: FIR benchmark (Eq. 18), 500 Hz reference,
fs = 10 kHz, L = 32, mu_w = 0.01 unless varied, frame N = 1 (the paper's per-sample algorithm),
1 s of control.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import sys
import time
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import core_speed  # bench/core_speed.py (this directory is on sys.path when run as a script)

from avc_bringup.pipeline import RunConfig, run
from avc_bringup.reference_loop import LoopParams, run_loop

VARIANCES = (0.001, 0.01, 0.1)
METHODS = ('modified', 'eriksson', 'fxlms-true-s')
HARMONIC_REF = {'harmonics': ((2, 0.5), (3, 0.3)), 'ref_noise_std': 0.1}


def summarise(cfg: RunConfig) -> dict[str, Any]:
    """Run one configuration; return its figures (no signals)."""
    res = run(cfg, progress=False)
    s = res.summary()
    s.pop('params')
    return s


def seed_table(seeds: int, pool) -> list[dict[str, Any]]:
    """Methods x probe variances (and the harmonic/noise reference, and pre-identification)."""
    jobs: list[tuple[str, RunConfig]] = []
    for method in METHODS:
        for var in VARIANCES if method != 'fxlms-true-s' else (0.0,):
            for seed in range(seeds):
                jobs.append((f'{method} | sigma2={var}',
                             RunConfig(method=method, probe_variance=var or 0.001, seed=seed)))
    for method in ('modified', 'fxlms-true-s'):
        for seed in range(seeds):
            jobs.append((f'{method} | harmonics+noise ref, sigma2=0.01',
                         RunConfig(method=method, probe_variance=0.01, seed=seed, **HARMONIC_REF)))
    for var in VARIANCES:
        for seed in range(seeds):
            jobs.append((f'modified | sigma2={var}, 0.05 s pre-id',
                         RunConfig(method='modified', probe_variance=var, seed=seed, preid_s=0.05)))
    results = pool.map(summarise, [cfg for _, cfg in jobs])
    rows: dict[str, list[dict[str, Any]]] = {}
    for (label, _), res in zip(jobs, results, strict=True):
        rows.setdefault(label, []).append(res)
    table = []
    for label, runs in rows.items():
        atts = [r['attenuation_db'] for r in runs if r['attenuation_db'] is not None]
        t20 = [r['time_to_20db_s'] for r in runs if r['time_to_20db_s'] is not None]
        table.append({
            'case': label,
            'runs': len(runs),
            'median_attenuation_db': statistics.median(atts) if atts else None,
            'worst_attenuation_db': min(atts) if atts else None,
            'diverged': sum(r['diverged'] for r in runs),
            'amplified': sum(1 for a in atts if a < 0.0),
            'median_time_to_20db_s': statistics.median(t20) if len(t20) == len(runs) else None,
            'reached_20db': len(t20),
            'median_delta_s_db': _median([r['delta_s_db'] for r in runs]),
            'mu_max_eq20': runs[0]['mu_max_eq20'],
        })
    return table


def _median(values: list[float | None]) -> float | None:
    vals = [v for v in values if v is not None]
    return statistics.median(vals) if vals else None


def speed_table(repeats: int = 3) -> list[dict[str, Any]]:
    """Samples/s of controller + identifier cores (modified; bench/core_speed.py, median of
    ``repeats``), and of the per-sample reference loop."""
    rows = []
    for r in core_speed.measure(repeats, 0.5):
        rows.append({'shape': r['shape'], 'frame': r['frame'], 'taps': r['taps'],
                     'cores_samples_per_s': r['median_samples_per_s']})
    for shape in core_speed.SHAPES:
        rows.append({'shape': 'x'.join(map(str, shape)), 'frame': 'per-sample loop', 'taps': 32,
                     'cores_samples_per_s': _time_loop(shape)})
    return rows


def _time_loop(shape: tuple[int, int, int]) -> float:
    i, j, k = shape
    samples = 1000
    rng = np.random.default_rng(2)
    opts = core_speed.mimo_options(i, j, k)
    t0 = time.perf_counter()
    run_loop(LoopParams(), rng.standard_normal((samples, i)), rng.standard_normal((samples, k)),
             opts['secondary'], rng.standard_normal((samples, j)))
    return samples / (time.perf_counter() - t0)


def figures(out: Path) -> dict[str, Any]:
    """Figs. 14, 16 and 17 of the paper, as PNG."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig14 = {}
    fig, ax = plt.subplots(figsize=(8, 4))
    for mu in (0.1, 0.01, 0.001, 0.0001):
        res = run(RunConfig(method='fxlms-true-s', mu_w=mu, duration_s=0.1), progress=False)
        t = np.arange(len(res.e)) / res.fs
        ax.plot(t, res.e[:, 0], lw=0.8, label=f'mu_w = {mu}')
        fig14[str(mu)] = res.summary()['attenuation_db']
    ax.set(xlabel='time [s]', ylabel='e(k)', title='Fig. 14: FxLMS (true S), step sizes')
    ax.set_ylim(-2, 2)
    ax.legend()
    fig.savefig(out / 'fig14_mu_w.png', dpi=110, bbox_inches='tight')
    plt.close(fig)

    fig16 = {}
    fig, axes = plt.subplots(len(VARIANCES), 1, figsize=(8, 8), sharex=True)
    for ax, var in zip(axes, VARIANCES, strict=True):
        for method in METHODS:
            res = run(RunConfig(method=method, probe_variance=var, duration_s=0.2),
                      progress=False)
            t = np.arange(len(res.e)) / res.fs
            ax.plot(t, res.e[:, 0], lw=0.7, label=method)
            fig16[f'{method}|{var}'] = res.summary()['attenuation_db']
        ax.set(ylabel='e(k)', title=f'sigma^2 = {var}')
        ax.set_ylim(-2, 2)
        ax.legend(loc='upper right', fontsize=8)
    axes[-1].set_xlabel('time [s]')
    fig.suptitle('Fig. 16: modified vs Eriksson vs FxLMS (true S)')
    fig.savefig(out / 'fig16_variance.png', dpi=110, bbox_inches='tight')
    plt.close(fig)

    res = run(RunConfig(method='modified', probe_variance=0.01, duration_s=0.2),
              snapshots_s=(0.002, 0.01), progress=False)
    w = np.linspace(0, np.pi, 512)
    zk = np.exp(-1j * np.outer(w, np.arange(res.s_true.shape[-1])))
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    curves = [('true S', res.s_true)] + [(f'S_hat at {t} s', h)
                                         for t, h in res.s_hat_snapshots.items()]
    fig17 = {}
    for label, h in curves:
        resp = zk @ h[0, 0]
        a1.plot(w / np.pi, 20 * np.log10(np.abs(resp) + 1e-12), label=label)
        a2.plot(w / np.pi, np.angle(resp), label=label)
        k500 = np.exp(-1j * 2 * np.pi * 500 / 1e4 * np.arange(len(h[0, 0])))
        fig17[label] = {'phase_at_500hz_rad': float(np.angle(k500 @ h[0, 0]))}
    a1.set(ylabel='|S| [dB]', title='Fig. 17: online identification (modified, sigma^2 = 0.01)')
    a2.set(xlabel='normalised frequency (x pi rad/sample)', ylabel='phase [rad]')
    a1.legend()
    fig.savefig(out / 'fig17_s_hat.png', dpi=110, bbox_inches='tight')
    plt.close(fig)
    return {'fig14_attenuation_db': fig14, 'fig16_attenuation_db_0p2s': fig16, 'fig17': fig17}


def print_table(rows: list[dict[str, Any]], columns: list[str]) -> None:
    """Print rows as a fixed-width table."""
    def cell(v: Any) -> str:
        if v is None:
            return '-'
        return f'{v:.4g}' if isinstance(v, float) else str(v)

    widths = [max(len(c), *(len(cell(r.get(c))) for r in rows)) for c in columns]
    print('  '.join(c.ljust(w) for c, w in zip(columns, widths, strict=True)))
    for r in rows:
        print('  '.join(cell(r.get(c)).ljust(w) for c, w in zip(columns, widths, strict=True)))


def main() -> int:
    """Run everything; print tables; write JSON and plots."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seeds', type=int, default=10)
    ap.add_argument('--out', type=Path, default=Path('bench/out'))
    ap.add_argument('--skip-speed', action='store_true')
    ap.add_argument('--skip-figures', action='store_true')
    ap.add_argument('--jobs', type=int, default=2)
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    report: dict[str, Any] = {'defaults': dataclasses.asdict(RunConfig())}
    t0 = time.perf_counter()
    with get_context('spawn').Pool(args.jobs) as pool:
        report['seeds'] = seed_table(args.seeds, pool)
    print(f'\n== {args.seeds} seeds, 1 s runs, N = 1, L = 32, mu_w = 0.01 '
          f'({time.perf_counter() - t0:.0f} s)')
    print_table(report['seeds'], ['case', 'median_attenuation_db', 'worst_attenuation_db',
                                  'diverged', 'amplified', 'median_time_to_20db_s',
                                  'reached_20db', 'median_delta_s_db'])
    if not args.skip_figures:
        report['figures'] = figures(args.out)
        print(f"\nEq. 20 bound mu_max = {report['seeds'][0]['mu_max_eq20']:.3g}; Fig. 14 "
              f"attenuation by mu_w: {report['figures']['fig14_attenuation_db']}")
    if not args.skip_speed:
        report['speed'] = speed_table()
        print('\n== speed of controller + identifier cores (modified), samples/s')
        print_table(report['speed'], ['shape', 'frame', 'taps', 'cores_samples_per_s'])
    path = args.out / 'paper_benchmark.json'
    path.write_text(json.dumps(report, indent=2, default=str) + '\n')
    print(f'\nwrote {path}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
