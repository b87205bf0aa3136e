"""Robustness scan of the online-identification methods on the paper's FIR benchmark (issue 2).

For every (scenario, method, probe variance sigma^2) it runs seeds 0..9 (1 s of control, fs = 10
kHz, L = 32, mu_w = 0.01, default configuration of the method) and reports the median and worst
attenuation over the last 20 % (10 log10 P_d / P_e, positive = reduced), the number of failed
runs (diverged: non-finite or |e| > 1000 max|d|; or stuck: |u| at the force limit in the last
20 %), the median / worst time to 20 dB
(10 ms sliding window, from the start of control), the median time at which the identification
gate opened and the watchdog resets. Prints a table and writes bench/out/fir_robustness_scan.json.
The runs and their figures are bench/fir_runs.py, shared with bench/robustness.py.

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
import pathlib
import time

import numpy as np
from fir_runs import (
    METHODS,
    ROOT,
    SCENARIOS,
    Job,
    make_jobs,
    map_jobs,
    method_variances,
    run_figures,
    run_job,
)


def one(job: Job) -> dict:
    """One run's figures (fir_runs.run_figures)."""
    return run_figures(job[0], *run_job(job))


def summarise(rows: list[dict]) -> dict:
    att = [r['attenuation_db'] for r in rows if not r['failed']]
    att_all = [r['attenuation_db'] if not r['failed'] else -float('inf') for r in rows]
    t20 = [r['time_to_20db_s'] if r['time_to_20db_s'] is not None else float('inf')
           for r in rows]
    gate = [r['gate_opened_s'][0] for r in rows if r['gate_opened_s']]
    return {'median_db': float(np.median(att_all)), 'worst_db': float(np.min(att_all)),
            'best_db': float(np.max(att)) if att else None,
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
    methods = args.method or list(METHODS)
    variances = args.variance or [0.001, 0.01, 0.1]
    seeds = range(5 if args.quick else args.seeds)
    ctl, ident = json.loads(args.ctl), json.loads(args.id)
    jobs = make_jobs(scenarios, methods, variances, seeds, args.frame, ctl, ident)
    t0 = time.perf_counter()
    rows = map_jobs(one, jobs, args.jobs)
    wall = time.perf_counter() - t0
    table = []
    hdr = (f"{'scenario':10s} {'method':15s} {'sigma2':>7s} {'median':>8s} {'worst':>8s} "
           f"{'failed':>6s} {'t20 med':>8s} {'t20 max':>8s} {'gate med':>8s} {'resets':>6s}")
    print(hdr)
    for sc in scenarios:
        for m in methods:
            for v in method_variances(m, variances):
                sel = [r for r in rows if (r['scenario'], r['method'], r['variance']) == (sc, m, v)]
                s = summarise(sel)
                table.append({'scenario': sc, 'method': m, 'variance': v, **s})
                g = s['gate_open_median_s']
                print(f"{sc:10s} {m:15s} {v:7.3g} {s['median_db']:8.1f} {s['worst_db']:8.1f} "
                      f"{s['failed']:3d}/{s['runs']:<2d} {s['t20_median_s']:8.4f} "
                      f"{s['t20_worst_s']:8.4f} {'-' if g is None else f'{g:8.4f}':>8s} "
                      f"{s['resets']:6d}")
    print(f'wall {wall:.0f} s, frame {args.frame}, ctl {ctl}, id {ident}')
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({'frame': args.frame, 'seeds': list(seeds),
                                    'controller_options': ctl,
                                    'identifier_options': ident, 'table': table,
                                    'runs': rows, 'wall_s': wall}, indent=1))


if __name__ == '__main__':
    main()
