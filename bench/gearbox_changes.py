"""Changes of the actuators' force constant on the every-order gearbox configuration.

What it measures (``avc_bringup.presets.gearbox_run_config``, 500 rpm, in process): for each
change ('gain3', 'gain0.3', 'sign-flip': both GMAs' force constant x 3, x 0.3 or reversed at
``--at`` s of control) and seed, the run beside the same seed's run without the change (same
noise and probe samples):

* overall attenuation (10 log10 P_d / P_e, positive = reduced, both sensors pooled) in 0.15 s
  windows; "back" is the time from the change to the end of the first window from which every
  later window is within 3 dB of the unchanged run's, with at least CONFIRM windows after it;
* the last 0.5 s of both runs, the largest drive |u| after the change;
* the probe: rms of v' over the 0.5 s before the change and its largest 0.15 s rms after it
  (the Eq. 19 gain's rise), in dB;
* Delta S per controlled order (the 2 x 2 path at h f_m from the true S after the change and
  S_hat: 20 log10 ||S - S_hat|| / ||S||, Frobenius), median over the orders below the fade
  band, just before the change, 0.5 s and 2 s after it: whether the identification follows.

Run: ``./avc python bench/gearbox_changes.py [--seeds 4] [--first-seed 0] [--change gain3 ...]``;
prints the table and a summary per change, writes bench/out/gearbox_changes.json.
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

from avc_bringup.pipeline import build_cores, run
from avc_bringup.presets import gearbox_run_config
from secondary_path_id.identifier import delta_s_at_db

OUT = Path(__file__).resolve().parent / 'out' / 'gearbox_changes.json'
WIN_S = 0.15
#: "back" needs at least this many later windows within 3 dB (0.45 s): a run that returns only
#: in its last window is not counted as back.
CONFIRM = 3
CHANGES = ('gain3', 'gain0.3', 'sign-flip')


def _windows(e: np.ndarray, d: np.ndarray, w: int) -> np.ndarray:
    n = (len(e) // w) * w
    pe = np.mean(e[:n].reshape(-1, w, e.shape[1]) ** 2, axis=(1, 2))
    pd = np.mean(d[:n].reshape(-1, w, d.shape[1]) ** 2, axis=(1, 2))
    return 10.0 * np.log10(pd / pe)


def _delta_s_orders(s_true: np.ndarray, s_hat: np.ndarray, freqs: np.ndarray,
                    fs: float) -> float:
    return float(np.median(delta_s_at_db(s_true, s_hat, freqs, fs)))


def one(job: tuple[str, int, float, float]) -> dict[str, Any]:
    change, seed, at_s, duration = job
    base: dict[str, Any] = {'seed': seed, 'duration_s': duration}
    extra = os.environ.get('AVC_BENCH_OVERRIDES')  # experiments: RunConfig overrides as JSON
    if extra:
        base.update(json.loads(extra))
    snaps = (at_s - 0.01, at_s + 0.5, min(at_s + 2.0, duration))
    ref = run(gearbox_run_config(**base), progress=False)
    cfg = gearbox_run_config(change_at_s=at_s, change=change, **base)
    res = run(cfg, progress=False, snapshots_s=snaps)
    fs, w = cfg.fs, round(WIN_S * cfg.fs)
    a_ref, a_run = _windows(ref.e, ref.d, w), _windows(res.e, res.d, w)
    k0 = round(at_s * fs) // w + 1  # first window wholly after the change
    ok = np.abs(a_run - a_ref) <= 3.0
    back = None
    latest = (len(ok) - CONFIRM) * w / fs - at_s  # the latest "back" the run can show
    for k in range(k0, len(ok) - CONFIRM):  # back, and staying back for CONFIRM windows
        if ok[k:].all():
            back = (k + 1) * w / fs - at_s
            break
    last = slice(len(res.e) - round(0.5 * fs), len(res.e))
    pooled = lambda r: float(10 * np.log10(np.mean(r.d[last] ** 2) / np.mean(r.e[last] ** 2)))  # noqa: E731
    a = round(at_s * fs)
    v_before = float(np.sqrt(np.mean(res.v[a - round(0.5 * fs):a] ** 2)))
    v_after = max(float(np.sqrt(np.mean(res.v[k:k + w] ** 2)))
                  for k in range(a, len(res.v) - w + 1, w))
    cores = build_cores(cfg)
    s_after = cores.plant.secondary_path(cfg.taps, at_sample=cfg.change_sample + 1)
    s_before = cores.plant.secondary_path(cfg.taps, at_sample=0)
    f_m = 28 * float(cfg.plant_options['rpm']) / 60.0
    cut = float(cfg.plant_options['order_cutoff_hz']) - float(cfg.plant_options['order_fade_hz'])
    freqs = np.array([h * f_m for h in cfg.plant_options['harmonics'] if h * f_m < cut])
    ds = [_delta_s_orders(s_before if t < at_s else s_after, res.s_hat_snapshots[t], freqs, fs)
          for t in snaps]
    return {'change': change, 'seed': seed, 'diverged': bool(res.diverged),
            'back_s': back, 'back_measurable_s': latest, 'last_db': pooled(res),
            'unchanged_last_db': pooled(ref),
            'max_drive_after_n': float(np.max(np.abs(res.u[a:]))),
            'probe_rise_db': float(20 * np.log10(v_after / v_before)) if v_before > 0 else None,
            'delta_s_orders_db': {'before': ds[0], 'after_0.5s': ds[1], 'after_2s': ds[2]},
            'watchdog_events': len(res.watchdog_events)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--seeds', type=int, default=4)
    p.add_argument('--first-seed', type=int, default=0, help='seeds first .. first + seeds - 1')
    p.add_argument('--change', action='append', choices=CHANGES)
    p.add_argument('--at', type=float, default=2.0, help='time of the change [s of control]')
    p.add_argument('--duration', type=float, default=5.0, help='seconds of control')
    args = p.parse_args(argv)
    jobs = [(c, s, args.at, args.duration) for c in (args.change or CHANGES)
            for s in range(args.first_seed, args.first_seed + args.seeds)]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(2) as pool:
        rows = list(pool.map(one, jobs))
    rpm = float(gearbox_run_config(**json.loads(os.environ.get('AVC_BENCH_OVERRIDES') or '{}'))
                .plant_options['rpm'])
    print(f'gearbox, every order, {rpm:g} rpm: force constant changed at {args.at:g} s of '
          f'{args.duration:g} s (overall dB pooled over s3/s4, positive = reduced)')
    print(f"  {'change':<10} {'seed':>4} {'back <= 3 dB of unchanged':>26} {'last 0.5 s':>11} "
          f"{'unchanged':>10} {'max |u|':>8} {'probe rise':>10} "
          f"{'dS orders before / +0.5 / +2 s':>31}")
    for r in rows:
        ds = r['delta_s_orders_db']
        back = (f"not by {r['back_measurable_s']:.2f} s" if r['back_s'] is None
                else f"{r['back_s']:.2f} s")
        rise = 'n/a' if r['probe_rise_db'] is None else f"{r['probe_rise_db']:+.0f} dB"
        print(f"  {r['change']:<10} {r['seed']:>4} {back:>26} {r['last_db']:9.1f} dB "
              f"{r['unchanged_last_db']:8.1f} dB {r['max_drive_after_n']:6.0f} N {rise:>10} "
              f"{ds['before']:9.1f} / {ds['after_0.5s']:5.1f} / {ds['after_2s']:5.1f} dB"
              + ('  DIVERGED' if r['diverged'] else ''))
    for c in dict.fromkeys(r['change'] for r in rows):
        sub = [r for r in rows if r['change'] == c]
        backs = [r['back_s'] for r in sub if r['back_s'] is not None]
        worst = min(r['last_db'] - r['unchanged_last_db'] for r in sub)
        print(f"  {c}: back in {len(backs)}/{len(sub)}"
              + (f" (median {np.median(backs):.2f} s, worst {max(backs):.2f} s)" if backs else '')
              + f'; last 0.5 s against the unchanged run: worst {worst:+.1f} dB')
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({'rows': rows, 'wall_s': time.perf_counter() - t0,
                               'loadavg': os.getloadavg(), 'args': vars(args)}, indent=1))
    print(f'wrote {OUT} ({time.perf_counter() - t0:.0f} s)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
