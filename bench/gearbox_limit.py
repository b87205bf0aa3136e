"""Physical limit of the overall attenuation at s3/s4 vs speed (avc_bringup.limit).

For each speed and cut-off: every mesh order h with h f_m < cut-off is cancelled by the
least-squares forces of the 2 actuators, per harmonic, on the linearised secondary path (the
"linear limit"), and the forces are checked open loop on the simulated plant, first as they are
(the plant is linear time-periodic: the orders couple, so they fall short), then refined by the
harmonic-balance iteration to the fixed point a converged per-harmonic controller reaches (the
"converged limit"). Default: 500-1500 rpm, cut-offs 0.45 fs and fs/2 = 5 kHz, seed 0, 1 s
segments after 0.5 s of settling. With ``--actuator-gain G --force-limit F``: the actuators at
G x their force constant and every peak force bounded to F newtons (the forces minimise the
residual lines under the bound, avc_bringup.bounded_forces): the limit with weak actuators.
Prints the tables and writes bench/out/gearbox_limit.json.

    OPENBLAS_NUM_THREADS=1 ./avc python bench/gearbox_limit.py [--rpm 500 --rpm 1000]
        [--cutoff-hz 5000] [--seed 0] [--no-sim] [--actuator-gain 0.3 --force-limit 200]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import sys
import time
from typing import Any

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

from avc_bringup.limit import DEFAULT_CUTOFF_FRACTION, LimitResult, harmonic_limit
from gear_plant_sim.gearbox import GearboxParams

ROOT = pathlib.Path(__file__).resolve().parents[1]
OUT = ROOT / 'bench' / 'out'
FS = 10_000.0
RPMS = (500.0, 750.0, 1000.0, 1250.0, 1500.0)
CUTOFFS = (DEFAULT_CUTOFF_FRACTION * FS, FS / 2.0)


def _pair(x: tuple[float, float] | None) -> str:
    return '    -       -  ' if x is None else f'{x[0]:7.2f} {x[1]:7.2f}'


def print_tables(rows: list[tuple[LimitResult, float]]) -> None:
    u_max = GearboxParams().u_max
    print('Linear limit [dB] (per-harmonic LS forces on the linearised S; + = reduced)')
    print(f'{"rpm":>6} {"f_m":>7} {"cutoff":>7} {"H":>3}  {"s3":>7} {"s4":>7} {"pooled":>7}  '
          f'{"1-3 s3":>7} {"1-3 s4":>7}  {"P_harm":>6}  {"F_max":>6} {"@h":>3} {"cond":>6} '
          f'{"u_peak":>6}')
    for r, _ in rows:
        print(f'{r.rpm:6.0f} {r.f_m_hz:7.1f} {r.cutoff_hz:7.0f} {len(r.orders):3d}  '
              f'{_pair(r.limit_db)} {r.limit_db_overall:7.2f}  {_pair(r.limit_first3_db)}  '
              f'{min(r.harmonic_power_fraction):6.4f}  {r.max_force_n:6.1f} '
              f'{r.max_force_order:3d} {r.path_condition[r.orders.index(r.max_force_order)]:6.1f} '
              f'{max(r.peak_force_n):6.1f}' + ('  SATURATED' if r.saturated else ''))
    print('P_harm: fraction of the power of d in the controlled lines (the lower sensor); F_max: '
          'largest LS force amplitude [N] at order @h; cond: condition number of S there; '
          'u_peak: max |u(t)| [N]')
    if all(r.open_loop is None for r, _ in rows):
        return
    print('\nSimulated open loop [dB]: the linear LS forces as they are, and after the harmonic-'
          'balance iteration (converged)')
    print(f'{"rpm":>6} {"cutoff":>7}  {"lin s3":>7} {"lin s4":>7}  {"conv s3":>7} {"conv s4":>7} '
          f'{"pooled":>7} {"-lin":>6}  {"it":>2}  {"F_max":>6} {"@h":>3} {"u_peak":>6} '
          f'{"gap":>5} {"wall":>5}')
    for r, wall in rows:
        ol, cv = r.open_loop, r.converged
        if ol is None:
            continue
        if cv is None:
            print(f'{r.rpm:6.0f} {r.cutoff_hz:7.0f}  {_pair(ol.limit_db)}')
            continue
        flags = ('' if cv.converged else '  NOT CONVERGED') + (
            '  SATURATED' if max(cv.peak_force_n) >= u_max else '')
        print(f'{r.rpm:6.0f} {r.cutoff_hz:7.0f}  {_pair(ol.limit_db)}  {_pair(cv.limit_db)} '
              f'{cv.limit_db_overall:7.2f} {cv.limit_db_overall - r.limit_db_overall:6.2f}  '
              f'{cv.iterations:2d}  {cv.max_force_n:6.1f} {cv.max_force_order:3d} '
              f'{max(cv.peak_force_n):6.1f} {cv.contact_loss_fraction:5.3f} {wall:5.1f}' + flags)
    print('lin: the linear LS forces applied open loop; conv: the forces of the harmonic-balance '
          'fixed point; -lin: pooled converged minus pooled linear limit; gap: fraction of the '
          'samples out of front contact; u_peak: max |u(t)| [N] (limit '
          f'{u_max:.0f} N); wall [s] per operating point')


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--rpm', type=float, action='append',
                    help=f'speed [rpm], repeatable (default {", ".join(f"{r:g}" for r in RPMS)})')
    ap.add_argument('--cutoff-hz', type=float, action='append',
                    help='cut-off [Hz], repeatable (default 0.45 fs and fs/2)')
    ap.add_argument('--seed', type=int, default=0, help='sensor-noise seed (default 0)')
    ap.add_argument('--no-sim', action='store_true', help='linear limit only (no open-loop runs)')
    ap.add_argument('--actuator-gain', type=float, default=1.0,
                    help="both actuators' force constant relative to the design's (default 1)")
    ap.add_argument('--force-limit', type=float, default=None, metavar='N',
                    help='bound every actuator\'s peak force [N] (default: unbounded '
                    'least-squares forces)')
    args = ap.parse_args()
    if args.actuator_gain == 0.0 or (args.force_limit is not None and args.force_limit <= 0.0):
        ap.error('--actuator-gain must be non-zero and --force-limit > 0')
    rpms = tuple(args.rpm) if args.rpm else RPMS
    cutoffs = tuple(args.cutoff_hz) if args.cutoff_hz else CUTOFFS
    rows: list[tuple[LimitResult, float]] = []
    for rpm in rpms:
        for cut in cutoffs:
            t0 = time.perf_counter()
            res = harmonic_limit(rpm, fs=FS, cutoff_hz=cut, seed=args.seed,
                                 simulate=not args.no_sim, actuator_gain=args.actuator_gain,
                                 force_limit_n=args.force_limit)
            rows.append((res, time.perf_counter() - t0))
    print_tables(rows)
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    payload: dict[str, Any] = {
        'rows': [dict(r.as_dict(), wall_s=wall) for r, wall in rows],
        'rpms': rpms, 'cutoffs_hz': cutoffs, 'seed': args.seed, 'simulate': not args.no_sim,
        'actuator_gain': args.actuator_gain, 'force_limit_n': args.force_limit,
        'fs': FS, 'u_max_N': GearboxParams().u_max,
        'openblas_threads': os.environ.get('OPENBLAS_NUM_THREADS'), 'loadavg': load,
        'machine': platform.machine(), 'cpus': os.cpu_count(),
        'python': platform.python_version(),
    }
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / 'gearbox_limit.json'
    path.write_text(json.dumps(payload, indent=1))
    print(f'wrote {path}')
    ok = all(r.converged is None or r.converged.converged for r, _ in rows)
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
