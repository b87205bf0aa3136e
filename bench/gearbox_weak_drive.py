"""Actuators too weak for the disturbance: the controller against the force-bounded limit.

Why: when the actuators' force constant drops (a drifting d33, a lost prestress) the forces
that cancel every order can exceed the drive's limit, and "back within 3 dB of the unchanged
run" may be out of reach of any controller. The yardstick is then the force-bounded limit
(``avc_bringup.limit.harmonic_limit(actuator_gain=g, force_limit_n=F)``: the forces that
minimise the residual lines with every actuator's peak at most F, refined on the simulated
plant by the bounded harmonic-balance iteration), at the drive's 200 N and at the controller's
own force limit (``newton_force_limit``, 180 N).

Random family (``--draws N --seed S``, draws not tuned on): speed uniform in 500-1500 rpm,
both force constants x g at 2 s of control, g uniform in 0.15-0.5, 5 s runs of
``gearbox_run_config`` in process, each beside the same draw's run without the change. Per
draw: the last 0.5 s (both sensors pooled, positive = reduced) of the changed run, of the
unchanged run, the bounded limits at 200 N and 180 N (pooled; at the changed gain), the
largest drive after the change, and whether the run diverged. Summary: the shortfall against
the 180 N limit (median, worst) and the draws within 3 dB of it.

    ./avc python bench/gearbox_weak_drive.py [--draws 12] [--seed 0]

Prints the table and writes bench/out/gearbox_weak_drive.json (with the machine's load).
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

from avc_bringup.limit import harmonic_limit
from avc_bringup.pipeline import run
from avc_bringup.presets import GEARBOX_CUTOFF_HZ, gearbox_run_config

OUT = Path(__file__).resolve().parent / 'out' / 'gearbox_weak_drive.json'
AT_S, DURATION_S, LAST_S = 2.0, 5.0, 0.5
DRIVE_LIMIT_N = 200.0


def _pooled(e: np.ndarray, d: np.ndarray, fs: float) -> float:
    last = slice(len(e) - round(LAST_S * fs), len(e))
    return float(10.0 * np.log10(np.sum(d[last] ** 2) / np.sum(e[last] ** 2)))


def one(job: tuple[int, float, float]) -> dict[str, Any]:
    """One draw: (index, rpm, force-constant factor)."""
    k, rpm, gain = job
    base = gearbox_run_config(seed=k, duration_s=DURATION_S, plant_options={'rpm': rpm})
    ref = run(base, progress=False)
    at = base.preid_samples + round(AT_S * base.fs)
    cfg = gearbox_run_config(seed=k, duration_s=DURATION_S,
                             plant_options={'rpm': rpm, 'actuator_gain_steps': ((at, gain),)})
    res = run(cfg, progress=False)
    force_limit = float(cfg.controller_options['newton_force_limit'])
    limits = {}
    for bound in (DRIVE_LIMIT_N, force_limit):
        lim = harmonic_limit(rpm, cutoff_hz=GEARBOX_CUTOFF_HZ, actuator_gain=gain,
                             force_limit_n=bound)
        limits[bound] = (lim.converged or lim.open_loop).limit_db_overall
    a = round(AT_S * cfg.fs)
    return {'draw': k, 'rpm': rpm, 'gain': gain, 'diverged': bool(res.diverged),
            'last_db': _pooled(res.e, res.d, cfg.fs), 'unchanged_db': _pooled(ref.e, ref.d, cfg.fs),
            'limit_drive_db': limits[DRIVE_LIMIT_N], 'limit_force_limit_db': limits[force_limit],
            'force_limit_n': force_limit, 'max_drive_after_n': float(np.max(np.abs(res.u[a:])))}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--draws', type=int, default=12)
    p.add_argument('--seed', type=int, default=0, help='seed of the draws')
    args = p.parse_args(argv)
    if args.draws < 1:
        p.error(f'--draws must be >= 1, got {args.draws}')
    rng = np.random.default_rng(args.seed)
    jobs = [(args.seed * 1000 + k, float(np.round(rng.uniform(500.0, 1500.0))),
             float(np.round(rng.uniform(0.15, 0.5), 3))) for k in range(args.draws)]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(2) as pool:
        rows = list(pool.map(one, jobs))
    print(f'gearbox, every order: force constants x g at {AT_S:g} s of {DURATION_S:g} s; last '
          f'{LAST_S:g} s, s3/s4 pooled, positive = reduced; limits bounded at '
          f'{DRIVE_LIMIT_N:g} N (drive) and {rows[0]["force_limit_n"]:g} N (force limit)')
    print(f"  {'draw':>5} {'rpm':>5} {'g':>6} {'result':>8} {'unchanged':>10} {'lim 200':>8} "
          f"{'lim F':>7} {'short':>6} {'max |u|':>8}")
    short = []
    for r in rows:
        gap = r['limit_force_limit_db'] - r['last_db']
        short.append(gap)
        print(f"  {r['draw']:>5} {r['rpm']:5.0f} {r['gain']:6.3f} {r['last_db']:6.1f} dB "
              f"{r['unchanged_db']:7.1f} dB {r['limit_drive_db']:6.1f} dB "
              f"{r['limit_force_limit_db']:5.1f} dB {gap:5.1f} {r['max_drive_after_n']:6.0f} N"
              + ('  DIVERGED' if r['diverged'] else ''))
    within = sum(g <= 3.0 for g in short)
    print(f'  short of the {rows[0]["force_limit_n"]:g} N limit: median {np.median(short):.1f} dB, '
          f'worst {max(short):.1f} dB; within 3 dB: {within}/{len(rows)}; diverged: '
          f'{sum(r["diverged"] for r in rows)}/{len(rows)}')
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({'rows': rows, 'args': vars(args), 'wall_s': time.perf_counter() - t0,
                               'loadavg': os.getloadavg()}, indent=1))
    print(f'wrote {OUT} ({time.perf_counter() - t0:.0f} s)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
