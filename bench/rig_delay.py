"""A rig's I/O delay on randomised cases: the adaptation of anc_controller.rig_delay against the
same case in lock-step, on draws the rules were not tuned on.

Each draw (seeded, in process, ``RunConfig.io_delay_frames``: the plant applies the drive d N
samples late, the controller and identifier adapted as the launcher adapts a rig):

* FIR family: the paper's benchmark plant with its secondary path (Eq. 18) behind 0-6 more
  samples of delay and scaled by 0.5-2, a tone of 200-2000 Hz, measurement noise 1e-3, d in
  2..6 frames, N in {20, 50, 100}, 4 s of control with the method's defaults (mu_w 0.01, online
  identification from zero). (Random 14-tap paths with gains of 0.3-3 x were tried first: the
  lock-step run itself failed in 22 of 24 draws, the identifier diverging at N = 200 with its
  default step (N mu_s / L_s = 3.1 > 2) and W amplifying where the path's gain is 3 x: that
  family measures the defaults' step sizes, issue 15, not the delay);
* gearbox family: the project's gearbox configuration at a random speed in 500-1500 rpm,
  d in 2..4 frames of N = 300, 4 s of control after the 1 s pre-identification.

Reported per draw: attenuation (10 log10 P_d / P_e, positive = reduced, last 0.5 s) in lock-step
(d = 0) and with the delay adapted, and with the delay not modelled (FIR family only: the
pre-2026-12-22 behaviour); a draw passes when the adapted run is not diverged and within 3 dB of
lock-step (FIR: or both below the measurement-noise floor, 40 dB of attenuation).

Run: ``./avc python bench/rig_delay.py [--fir 24] [--gearbox 6] [--seed 0]``; prints the table
and a summary, writes bench/out/rig_delay.json.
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

import numpy as np

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

from avc_bringup.pipeline import S_EQ18, RunConfig, run
from avc_bringup.presets import gearbox_run_config

OUT = Path(__file__).resolve().parent / 'out' / 'rig_delay.json'
FLOOR_DB = 40.0


def _tail_db(res: Any) -> float | None:
    if res.diverged:
        return None
    e, d = res.e[-5000:], res.d[-5000:]
    return float(10 * np.log10(np.mean(d ** 2) / np.mean(e ** 2)))


def fir_case(seed: int) -> dict[str, Any]:
    rng = np.random.default_rng([7, seed])
    tone = float(rng.uniform(200, 2000))
    lag, gain = int(rng.integers(0, 7)), float(rng.uniform(0.5, 2.0))
    s18 = np.asarray(S_EQ18, dtype=float).ravel()
    taps = np.concatenate((np.zeros(lag), gain * s18))
    d, n = int(rng.integers(2, 7)), int(rng.choice([20, 50, 100]))
    base = dict(plant='fir-benchmark', frame=n, duration_s=4.0, seed=seed, tone_hz=tone,
                meas_noise_std=1e-3, plant_options={'secondary': taps.reshape(1, 1, -1)})
    out = {'family': 'fir', 'seed': seed, 'd': d, 'N': n, 'tone_hz': round(tone, 1),
           'path_lag': lag, 'path_gain': round(gain, 2)}
    out['lockstep_db'] = _tail_db(run(RunConfig(**base)))
    out['adapted_db'] = _tail_db(run(RunConfig(**base, io_delay_frames=d)))
    out['unmodelled_db'] = _tail_db(run(RunConfig(
        **base, io_delay_frames=d, controller_options={'s_hat_delay': 0},
        identifier_options={'s_hat_delay': 0})))
    return out


def gearbox_case(seed: int) -> dict[str, Any]:
    rng = np.random.default_rng([11, seed])
    rpm, d = float(rng.uniform(500, 1500)), int(rng.integers(2, 5))
    cfg0 = gearbox_run_config(seed=seed, duration_s=4.0, plant_options={'rpm': rpm})
    out = {'family': 'gearbox', 'seed': seed, 'd': d, 'N': cfg0.frame, 'rpm': round(rpm, 1)}
    out['lockstep_db'] = _tail_db(run(cfg0))
    out['adapted_db'] = _tail_db(run(gearbox_run_config(
        seed=seed, duration_s=4.0, plant_options={'rpm': rpm}, io_delay_frames=d)))
    return out


#: Lock-step "controls" above this (per family): the FIR benchmark reaches its noise floor,
#: the gearbox 10-20 dB overall (its limit is 15-21 dB).
CONTROLS_DB = {'fir': 20.0, 'gearbox': 10.0}


def _passes(row: dict[str, Any]) -> bool | None:
    """Whether the adapted run does what lock-step does; None when lock-step itself does not
    control (< 20 dB): no measurement of the delay's adaptation."""
    a, b = row['lockstep_db'], row['adapted_db']
    if a is None or a < CONTROLS_DB[row['family']]:
        return None
    if b is None:
        return False
    return abs(a - b) <= 3.0 or (row['family'] == 'fir' and min(a, b) >= FLOOR_DB)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--fir', type=int, default=24, help='FIR draws')
    p.add_argument('--gearbox', type=int, default=6, help='gearbox draws')
    p.add_argument('--seed', type=int, default=0, help='first draw')
    p.add_argument('--workers', type=int, default=os.cpu_count() or 1)
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    jobs = [(fir_case, args.seed + i) for i in range(args.fir)] + \
           [(gearbox_case, args.seed + i) for i in range(args.gearbox)]
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(_call, jobs))

    def fmt(v: float | None) -> str:
        return 'diverged' if v is None else f'{v:7.1f}'

    print('family   seed  d    N  case                    lock-step   adapted  unmodelled  pass')
    for r in rows:
        case = (f"tone {r['tone_hz']:6.1f} Hz lag {r['path_lag']}" if r['family'] == 'fir'
                else f"{r['rpm']:6.1f} rpm")
        r['pass'] = _passes(r)
        print(f"{r['family']:7s} {r['seed']:5d} {r['d']:2d} {r['N']:4d}  {case:22s} "
              f"{fmt(r['lockstep_db']):>9s} {fmt(r['adapted_db']):>9s} "
              f"{fmt(r.get('unmodelled_db', float('nan'))):>11s}  "
              f"{'-' if r['pass'] is None else 'yes' if r['pass'] else 'NO'}")
    for fam in ('fir', 'gearbox'):
        sel = [r for r in rows if r['family'] == fam]
        if not sel:
            continue
        base = [r for r in sel if r['pass'] is not None]
        ok = sum(bool(r['pass']) for r in base)
        rest = [r for r in sel if r['pass'] is None]
        saved = sum(1 for r in rest if (r['adapted_db'] or -1e9) >= CONTROLS_DB[fam])
        um = [r['unmodelled_db'] for r in sel if 'unmodelled_db' in r]
        reach = sum(1 for v in um if v is not None and v >= 20)
        extra = f'; with the delay not modelled {reach} of {len(um)} reach 20 dB' if um else ''
        print(f'{fam}: lock-step controls (>= {CONTROLS_DB[fam]:g} dB) in {len(base)} of '
              f'{len(sel)} draws; the adapted rig is within 3 dB of it (or both past '
              f'{FLOOR_DB:g} dB) in {ok} of those {len(base)}; of the {len(rest)} where '
              f'lock-step does not control, the rig controls {saved}{extra}')
        for d in sorted({r['d'] for r in base}):
            sub = [r for r in base if r['d'] == d]
            print(f'  d = {d}: {sum(bool(r["pass"]) for r in sub)} of {len(sub)}')
    OUT.parent.mkdir(exist_ok=True)
    OUT.write_text(json.dumps({'rows': rows, 'wall_s': time.perf_counter() - t0,
                               'load': os.getloadavg()}, indent=1))
    print(f'wrote {OUT} ({time.perf_counter() - t0:.0f} s)')
    return 0


def _call(job: tuple) -> dict[str, Any]:
    fn, seed = job
    return fn(seed)


if __name__ == '__main__':
    sys.exit(main())
