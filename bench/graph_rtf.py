"""Real-time factor and frame round trip of the 4-process graph (FIR benchmark, fs = 10 kHz).

* lock-step: RTF = simulated time / wall time, measured by the plant from the step of frame 0
  to the last frame (the start-up joins excluded), for N = 10, 50, 100; median of ``--repeats``
  runs of ``--seconds`` of signal each;
* free-running: the plant paced by a wall-clock timer (N / fs per frame) for N = 10 and 100,
  ``--free-seconds`` of signal: missed frames (drive frames not there at the tick) and the frame
  round trip reference[k] published -> drive[k] received, p50 / p99 [ms].

Each run is ``avc_bringup.launcher.start_graph('fir-benchmark', ...)`` in its own
ROS_DOMAIN_ID with no extra subscriber (no tap, no recorder). Prints a table and writes
bench/out/graph_rtf.json (with the load average before and after: the machine is shared).

    ./avc python bench/graph_rtf.py                     # full: ~4 min
    ./avc python bench/graph_rtf.py --free-seconds 5    # smoke run
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / 'bench' / 'out' / 'graph_rtf.json'
LOCKSTEP_FRAMES = (10, 50, 100)
FREE_FRAMES = (10, 100)
TARGETS = {'lockstep_rtf': {10: 1.0, 100: 5.0}, 'free_missed': {100: 0}}
PATTERN = re.compile(
    r'run complete: (?P<frames>\d+) frames of \d+ samples \([\d.]+ s\), (?P<missed>\d+) missed; '
    r'(?P<wall>[\d.]+) s wall from the first reference, \d+ frames/s, real-time factor [\d.]+; '
    r'after frame 0: (?P<fps>\d+) frames/s, real-time factor (?P<rtf>[\d.]+); frame round trip '
    r'p50 (?P<p50>[\d.na]+) ms, p99 (?P<p99>[\d.na]+) ms')


def run_once(frame: int, seconds: float, mode: str, domain: int, log_root: Path,
             timeout: float) -> dict:
    """One graph run; the plant's figures."""
    from avc_bringup.launcher import start_graph
    log_dir = Path(tempfile.mkdtemp(prefix=f'{mode}-N{frame}-', dir=log_root))
    sets = ['*.match_timeout_s=60', f'plant.mode={mode}']
    handle = start_graph('fir-benchmark', domain_id=domain, log_dir=log_dir, duration=seconds,
                         runs=[f'frame={frame}'], sets=sets)
    try:
        status = handle.wait(timeout)
    finally:
        handle.stop()
    log = (log_dir / 'plant.log').read_text(errors='replace')
    m = PATTERN.search(log)
    if status != 0 or not m:
        raise RuntimeError(f'{mode} N = {frame}: status {status} ({handle.reason}); plant log:\n'
                           + log[-2000:])
    return {'frames': int(m['frames']), 'missed': int(m['missed']), 'rtf': float(m['rtf']),
            'frames_per_s': int(m['fps']), 'round_trip_p50_ms': float(m['p50']),
            'round_trip_p99_ms': float(m['p99']), 'wall_s': float(m['wall'])}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seconds', type=float, default=2.0, help='signal per lock-step run [s]')
    ap.add_argument('--repeats', type=int, default=3, help='lock-step runs per frame size')
    ap.add_argument('--free-seconds', type=float, default=60.0,
                    help='signal of each free-running run [s]')
    ap.add_argument('--domain-id', type=int, default=None,
                    help='ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID or from the pid)')
    ap.add_argument('--out', type=Path, default=OUT)
    args = ap.parse_args(argv)
    from avc_bringup.launcher import default_domain_id
    domain = default_domain_id() if args.domain_id is None else args.domain_id
    load_before = os.getloadavg()
    log_root = Path(tempfile.mkdtemp(prefix='graph_rtf-'))
    lockstep, free = {}, {}
    for n in LOCKSTEP_FRAMES:
        runs = [run_once(n, args.seconds, 'lockstep', domain, log_root, 60 + 30 * args.seconds)
                for _ in range(args.repeats)]
        lockstep[n] = {'rtf_median': statistics.median(r['rtf'] for r in runs),
                       'rtf_runs': [r['rtf'] for r in runs],
                       'round_trip_p50_ms': statistics.median(r['round_trip_p50_ms']
                                                              for r in runs),
                       'round_trip_p99_ms': statistics.median(r['round_trip_p99_ms']
                                                              for r in runs)}
        print(f'lock-step N = {n:3d}: RTF {lockstep[n]["rtf_median"]:.2f} '
              f'(runs {lockstep[n]["rtf_runs"]})', file=sys.stderr, flush=True)
    for n in FREE_FRAMES:
        r = run_once(n, args.free_seconds, 'free', domain, log_root, 90 + 3 * args.free_seconds)
        free[n] = r
        print(f'free N = {n:3d}: {r["missed"]} of {r["frames"]} missed', file=sys.stderr,
              flush=True)
    load_after = os.getloadavg()
    rows = [('mode', 'N', 'RTF (median)', 'missed / frames', 'round trip p50 / p99 [ms]',
             'target', 'met')]
    for n, r in lockstep.items():
        target = TARGETS['lockstep_rtf'].get(n)
        rows.append(('lock-step', str(n), f'{r["rtf_median"]:.2f}', '-',
                     f'{r["round_trip_p50_ms"]:.2f} / {r["round_trip_p99_ms"]:.2f}',
                     f'>= {target}x' if target else '-',
                     '-' if target is None else ('yes' if r['rtf_median'] >= target else 'NO')))
    for n, r in free.items():
        target = TARGETS['free_missed'].get(n)
        rows.append(('free', str(n), f'{r["rtf"]:.2f}', f'{r["missed"]} / {r["frames"]}',
                     f'{r["round_trip_p50_ms"]:.2f} / {r["round_trip_p99_ms"]:.2f}',
                     f'{target} missed' if target is not None else '-',
                     '-' if target is None else ('yes' if r['missed'] <= target else 'NO')))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    for row in rows:
        print('  '.join(c.ljust(w) for c, w in zip(row, widths, strict=True)))
    print(f'load average before {load_before}, after {load_after}; {os.cpu_count()} CPUs')
    result = {'fs': 10_000.0, 'seconds': args.seconds, 'repeats': args.repeats,
              'free_seconds': args.free_seconds, 'lockstep': lockstep, 'free': free,
              'targets': TARGETS, 'load_average_before': load_before,
              'load_average_after': load_after, 'cpus': os.cpu_count(),
              'python': platform.python_version(), 'machine': platform.machine(),
              'date': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2, default=str) + '\n')
    print(f'wrote {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
