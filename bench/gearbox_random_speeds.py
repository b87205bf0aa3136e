"""Constant speeds drawn at random: the every-order configuration against its limit.

Why: a table of round speeds (500, 750, 1000 ...) hides the speeds where the configuration
fails: where an alias of an order above fs/2 falls near a controlled order (28 f_m, or another
multiple k f_m, near fs), where an order sits in the fade band below the cut-off, or where the
orders above the cut-off carry most of the power (the limit itself below 15 dB). Draws not
tuned on: speed uniform in 500-1500 rpm, a random seed each (plant noise, probe), 2 s of
control after the pre-identification (``gearbox_run_config``, in process), the last 0.5 s.

Per draw: overall attenuation at s3 and s4 (10 log10 P_d / P_e, positive = reduced), the
physical limit at that speed (``avc_bringup.limit.harmonic_limit``, every order below the
cut-off cancelled, the harmonic-balance fixed point), the shortfall (limit - result, worst
sensor), the worst fully weighted order that stands >= 10 dB above the floor, the largest
drive, and the order guard's trips. Summary: draws >= 15 dB at both sensors, within 3 dB of
the limit, whose limit is below 15 dB, and the worst.

    ./avc python bench/gearbox_random_speeds.py [--draws 40] [--seed 0] [--preset-option
        KEY=JSON ...]

``--preset-option`` passes a keyword to ``gearbox_run_config`` (experiments, e.g.
``cutoff_hz=4500``). Prints the table and writes bench/out/gearbox_random_speeds.json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import numpy as np

from avc_bringup import pipeline
from avc_bringup.gearbox_report import ORDER_ABOVE_FLOOR_DB, REQUIRED_OVERALL_DB, gearbox_report
from avc_bringup.presets import gearbox_run_config

OUT = Path(__file__).resolve().parent / 'out' / 'gearbox_random_speeds.json'
RPM_LO, RPM_HI = 500.0, 1500.0
CONTROL_S = 2.0
NEAR_LIMIT_DB = 3.0


def one(job: tuple[int, float, int, dict[str, Any]]) -> dict[str, Any]:
    """One draw: (index, rpm, seed, preset keywords)."""
    k, rpm, seed, extra = job
    opts = dict(extra)
    plant = {'rpm': rpm, **opts.pop('plant_options', {})}
    cfg = gearbox_run_config(seed=seed, duration_s=CONTROL_S, plant_options=plant, **opts)
    res = pipeline.run(cfg, progress=False)
    rep = gearbox_report(cfg, res)
    seg = rep['segments'][0]
    row: dict[str, Any] = {'draw': k, 'rpm': rpm, 'seed': seed, 'diverged': bool(res.diverged),
                           'guard_trips': len(res.order_guard_events)}
    if 'overall_attenuation_db' not in seg:
        return row
    floor_ok = [o for o in seg['orders'] if o['weight'] >= 1.0 and all(
        20.0 * np.log10(a / f) >= ORDER_ABOVE_FLOOR_DB
        for a, f in zip(o['d_amplitude'], o['e_floor'], strict=True) if f > 0)]
    worst = min(floor_ok, key=lambda o: min(o['attenuation_db']), default=None)
    row.update(overall_db=seg['overall_attenuation_db'], limit_db=seg['limit_db'],
               short_db=max(lim - r for lim, r in zip(seg['limit_db'],
                                                      seg['overall_attenuation_db'],
                                                      strict=True)),
               max_drive_n=seg['max_drive_n'],
               worst_order=None if worst is None else
               {'order': worst['order'], 'f_hz': worst['f_hz'],
                'attenuation_db': worst['attenuation_db']})
    return row


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--draws', type=int, default=40)
    p.add_argument('--seed', type=int, default=0, help='seed of the draws')
    p.add_argument('--preset-option', action='append', default=[], metavar='KEY=JSON')
    p.add_argument('--workers', type=int, default=2)
    args = p.parse_args(argv)
    if args.draws < 1:
        p.error(f'--draws must be >= 1, got {args.draws}')
    extra: dict[str, Any] = {}
    for item in args.preset_option:
        key, sep, value = item.partition('=')
        if not sep:
            p.error(f'--preset-option {item!r}: KEY=JSON')
        try:
            extra[key] = json.loads(value)
        except json.JSONDecodeError:
            p.error(f'--preset-option {item!r}: the value is not JSON')
    rng = np.random.default_rng(args.seed)
    jobs = [(k, float(np.round(rng.uniform(RPM_LO, RPM_HI), 1)), int(rng.integers(10**6)), extra)
            for k in range(args.draws)]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(one, jobs))
    print(f'gearbox, every order, constant speeds drawn in {RPM_LO:g}-{RPM_HI:g} rpm: last 0.5 s '
          f'of {CONTROL_S:g} s of control, positive = reduced; limit: every order below the '
          'cut-off cancelled')
    print(f"  {'draw':>4} {'rpm':>7} {'s3':>6} {'s4':>6} {'limit s3/s4':>12} {'short':>6} "
          f"{'max |u|':>8} {'trips':>5}  worst order (f, dB s3/s4)")
    done = [r for r in rows if 'overall_db' in r]
    for r in sorted(done, key=lambda r: r['rpm']):
        w = r['worst_order']
        wtxt = '' if w is None else (f"{w['order']} ({w['f_hz']:.0f} Hz, "
                                     f"{w['attenuation_db'][0]:.1f}/{w['attenuation_db'][1]:.1f})")
        s3, s4 = r['overall_db']
        print(f"  {r['draw']:>4} {r['rpm']:7.1f} {s3:6.1f} {s4:6.1f}"
              f" {r['limit_db'][0]:5.1f}/{r['limit_db'][1]:<5.1f} {r['short_db']:6.1f} "
              f"{r['max_drive_n']:6.0f} N {r['guard_trips']:>5}  {wtxt}")
    for r in rows:
        if 'overall_db' not in r:
            print(f"  {r['draw']:>4} {r['rpm']:7.1f}  DIVERGED")
    n = len(rows)
    ok = [r for r in done if min(r['overall_db']) >= REQUIRED_OVERALL_DB]
    near = [r for r in done if r['short_db'] <= NEAR_LIMIT_DB]
    low_limit = [r for r in done if min(r['limit_db']) < REQUIRED_OVERALL_DB]
    failing = [r for r in done if min(r['overall_db']) < REQUIRED_OVERALL_DB]
    beyond = [r for r in failing if min(r['limit_db']) >= REQUIRED_OVERALL_DB]
    worst = min(done, key=lambda r: min(r['overall_db']))
    req = REQUIRED_OVERALL_DB
    print(f'  >= {req:g} dB at s3 and s4: {len(ok)}/{n}; within {NEAR_LIMIT_DB:g} dB of the '
          f'limit: {len(near)}/{n}; limit itself below {req:g} dB: {len(low_limit)}/{n}; '
          f'below {req:g} dB where the limit is not: {len(beyond)}/{n}; diverged: '
          f'{sum(r["diverged"] for r in rows)}/{n}')
    print(f"  median {np.median([min(r['overall_db']) for r in done]):.1f} dB (worst sensor), "
          f"worst {min(worst['overall_db']):.1f} dB at {worst['rpm']:.1f} rpm; median shortfall "
          f"{np.median([r['short_db'] for r in done]):.1f} dB")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({'rows': rows, 'args': vars(args), 'wall_s': time.perf_counter() - t0,
                               'loadavg': os.getloadavg()}, indent=1))
    print(f'wrote {OUT} ({time.perf_counter() - t0:.0f} s)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
