"""Robustness scan of the online-identification methods on the paper's FIR benchmark (issue 2).

For every (scenario, method, probe variance sigma^2) it runs seeds 0..9 (1 s of control, fs = 10
kHz, L = 32, mu_w = 0.01, default configuration of the method) and reports the median and worst
attenuation over the last 20 %, the number of failed runs (diverged: non-finite or |e| > 1000
max|d|; or stuck: |u| at the force limit in the last 20 %), the median / worst time to -20 dB
(10 ms sliding window, from the start of control), the median time at which the identification
gate opened and the watchdog resets. Prints a table and writes bench/out/fir_robustness_scan.json.

    ./avc python bench/fir_robustness_scan.py                       # the acceptance scan, N = 1
    ./avc python bench/fir_robustness_scan.py --frame 10 --quick    # exploration
    ./avc python bench/fir_robustness_scan.py --scenario preid --scenario harmonics

Scenarios: 'base' (pure 500 Hz tone), 'preid' (0.05 s of offline pre-identification),
'harmonics' (harmonics (2, 0.5), (3, 0.3) and broadband reference noise 0.1), 'sign-flip',
'delay6', 'gain0.3' and 'gain3' (secondary-path change at 1 s of a 2 s run: -S, 6 extra samples
of delay, 0.3 S, 3 S; metrics over the last 0.5 s).
At most two worker processes (--jobs).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time
from multiprocessing import Pool

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
ROOT = pathlib.Path(__file__).resolve().parents[1]
for pkg in ('avc_common', 'anc_controller', 'secondary_path_id', 'gear_plant_sim',
            'actuator_driver', 'avc_bringup'):
    path = str(ROOT / 'src' / pkg)
    if path not in sys.path:
        sys.path.insert(0, path)

import numpy as np  # noqa: E402

from avc_bringup import metrics  # noqa: E402
from avc_bringup.pipeline import RunConfig, run  # noqa: E402

SCENARIOS = {
    'base': {},
    'preid': {'preid_s': 0.05},
    'harmonics': {'harmonics': ((2, 0.5), (3, 0.3)), 'ref_noise_std': 0.1},
    'sign-flip': {'duration_s': 2.0, 'change_at_s': 1.0, 'change': 'sign-flip'},
    'delay6': {'duration_s': 2.0, 'change_at_s': 1.0, 'change': 'delay6'},
    'gain0.3': {'duration_s': 2.0, 'change_at_s': 1.0, 'change': 'gain0.3'},
    'gain3': {'duration_s': 2.0, 'change_at_s': 1.0, 'change': 'gain3'},
}
TAIL = {name: 0.25 for name, sc in SCENARIOS.items() if 'change_at_s' in sc}  # last 0.5 s of 2
FORCE_LIMIT = 200.0


def one(job: tuple) -> dict:
    scenario, method, var, seed, frame, ctl, ident = job
    cfg = RunConfig(method=method, probe_variance=var, seed=seed, frame=frame,
                    controller_options=dict(ctl), identifier_options=dict(ident),
                    **SCENARIOS[scenario])
    # Keep the controller to read the gate / watchdog state after the run.
    holder = {}
    import avc_bringup.pipeline as pl
    orig = pl.build_cores

    def spy(*a, **k):
        cores = orig(*a, **k)
        holder['c'] = cores
        return cores
    pl.build_cores = spy
    try:
        res = run(cfg, progress=False)
    finally:
        pl.build_cores = orig
    ctl_core = holder['c'].controller
    tail = TAIL.get(scenario, 0.2)
    ok = not res.diverged
    n_tail = round(len(res.u) * (1 - tail))
    stuck = bool(ok and np.max(np.abs(res.u[n_tail:]), initial=0.0) >= 0.999 * FORCE_LIMIT)
    att = metrics.attenuation_db(res.e, res.d, tail=tail) if ok else None
    t20 = metrics.time_to_db(res.e, res.d, res.fs) if ok else None
    opened = [(s - cfg.preid_samples) / cfg.fs for s in getattr(ctl_core, 'gate_opened_at', [])]
    return {'scenario': scenario, 'method': method, 'variance': var, 'seed': seed,
            'attenuation_db': att, 'diverged': res.diverged, 'stuck_at_clip': stuck,
            'failed': bool(res.diverged or stuck), 'time_to_20db_s': t20,
            'gate_opened_s': opened, 'watchdog_resets': int(getattr(ctl_core, 'resets', 0)),
            'wall_s': res.wall_time_s}


def summarise(rows: list[dict]) -> dict:
    att = [r['attenuation_db'] for r in rows if not r['failed']]
    att_all = [r['attenuation_db'] if not r['failed'] else float('inf') for r in rows]
    t20 = [r['time_to_20db_s'] if r['time_to_20db_s'] is not None else float('inf')
           for r in rows]
    gate = [r['gate_opened_s'][0] for r in rows if r['gate_opened_s']]
    return {'median_db': float(np.median(att_all)), 'worst_db': float(np.max(att_all)),
            'best_db': float(np.min(att)) if att else None,
            'failed': sum(r['failed'] for r in rows), 'runs': len(rows),
            't20_median_s': float(np.median(t20)), 't20_worst_s': float(np.max(t20)),
            'gate_open_median_s': float(np.median(gate)) if gate else None,
            'resets': sum(r['watchdog_resets'] for r in rows)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--scenario', action='append', choices=sorted(SCENARIOS))
    p.add_argument('--method', action='append')
    p.add_argument('--variance', action='append', type=float)
    p.add_argument('--seeds', type=int, default=10)
    p.add_argument('--frame', type=int, default=1)
    p.add_argument('--jobs', type=int, default=2, choices=(1, 2))
    p.add_argument('--ctl', default='{}', help='JSON dict of ControllerConfig overrides')
    p.add_argument('--id', default='{}', help='JSON dict of IdentifierConfig overrides')
    p.add_argument('--quick', action='store_true', help='5 seeds')
    p.add_argument('--out', type=pathlib.Path, default=ROOT / 'bench' / 'out' /
                   'fir_robustness_scan.json')
    args = p.parse_args()
    scenarios = args.scenario or ['base', 'preid', 'harmonics']
    methods = args.method or ['modified', 'modified-plain', 'eriksson', 'fxlms-true-s']
    variances = args.variance or [0.001, 0.01, 0.1]
    seeds = range(5 if args.quick else args.seeds)
    ctl = tuple(sorted(json.loads(args.ctl).items()))
    ident = tuple(sorted(json.loads(args.id).items()))
    jobs = [(sc, m, v, s, args.frame, ctl, ident) for sc in scenarios for m in methods
            for v in (variances if m != 'fxlms-true-s' else variances[:1]) for s in seeds]
    t0 = time.perf_counter()
    if args.jobs > 1:
        with Pool(args.jobs) as pool:
            rows = pool.map(one, jobs, chunksize=1)
    else:
        rows = [one(j) for j in jobs]
    wall = time.perf_counter() - t0
    table = []
    hdr = (f"{'scenario':10s} {'method':15s} {'sigma2':>7s} {'median':>8s} {'worst':>8s} "
           f"{'failed':>6s} {'t20 med':>8s} {'t20 max':>8s} {'gate med':>8s} {'resets':>6s}")
    print(hdr)
    for sc in scenarios:
        for m in methods:
            for v in (variances if m != 'fxlms-true-s' else variances[:1]):
                sel = [r for r in rows if (r['scenario'], r['method'], r['variance']) == (sc, m, v)]
                s = summarise(sel)
                table.append({'scenario': sc, 'method': m, 'variance': v, **s})
                g = s['gate_open_median_s']
                print(f"{sc:10s} {m:15s} {v:7.3g} {s['median_db']:8.1f} {s['worst_db']:8.1f} "
                      f"{s['failed']:3d}/{s['runs']:<2d} {s['t20_median_s']:8.4f} "
                      f"{s['t20_worst_s']:8.4f} {'-' if g is None else f'{g:8.4f}':>8s} "
                      f"{s['resets']:6d}")
    print(f'wall {wall:.0f} s, frame {args.frame}, ctl {dict(ctl)}, id {dict(ident)}')
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({'frame': args.frame, 'seeds': list(seeds),
                                    'controller_options': dict(ctl),
                                    'identifier_options': dict(ident), 'table': table,
                                    'runs': rows, 'wall_s': wall}, indent=1))


if __name__ == '__main__':
    main()
