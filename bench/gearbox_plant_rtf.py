"""Real-time factor of the gearbox plant alone vs frame size (EXPECTED_RESULTS.md D7, D8).

RTF = simulated time / wall time for 1 s of simulated time at 500 rpm, R = 4, n_tau = 16, u = 0,
median of 3 repeats per frame size, after one warm-up run (the sample-product cache fills
during the first ~300 samples and is kept across ``reset``). Writes
bench/out/gearbox_plant_rtf.json.

    OPENBLAS_NUM_THREADS=1 ./avc python bench/gearbox_plant_rtf.py          # or
    OPENBLAS_NUM_THREADS=1 PYTHONPATH=src/gear_plant_sim .venv/bin/python bench/gearbox_plant_rtf.py
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import sys

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
ROOT = pathlib.Path(__file__).resolve().parents[1]
try:
    import gear_plant_sim.gearbox  # noqa: F401
except ImportError:
    sys.path.insert(0, str(ROOT / 'src' / 'gear_plant_sim'))

from gear_plant_sim.gearbox import checks  # noqa: E402

FRAMES = (1, 10, 50, 100, 500)
SPEC_D8 = {1: 1.45, 10: 5.2, 50: 7.6, 100: 8.3, 500: 8.0}  # EXPECTED_RESULTS.md D8


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seconds', type=float, default=1.0)
    ap.add_argument('--repeats', type=int, default=3)
    ap.add_argument(
        '--substep-path',
        action='store_true',
        help='also time the one-mat-vec-per-sub-step path (sample_products=False)',
    )
    args = ap.parse_args()
    rows = []
    variants = [('sample products', True)]
    if args.substep_path:
        variants.append(('per sub-step', False))
    for label, sp in variants:
        for f in FRAMES:
            med, all_ = checks.real_time_factor(
                f, seconds=args.seconds, repeats=args.repeats, sample_products=sp
            )
            rows.append(
                {
                    'path': label,
                    'frame': f,
                    'rtf_median': med,
                    'rtf_runs': all_,
                    'spec_d8': SPEC_D8[f],
                }
            )
    print(f'{"path":<16} {"frame":>6} {"RTF (median)":>13} {"runs":>24} {"SPEC D8":>8}')
    for r in rows:
        runs = ' '.join(f'{x:.2f}' for x in r['rtf_runs'])
        print(
            f'{r["path"]:<16} {r["frame"]:>6} {r["rtf_median"]:>13.2f} {runs:>24} {r["spec_d8"]:>8}'
        )
    ok = all(
        r['rtf_median'] >= 3.0 for r in rows if r['frame'] >= 10 and r['path'] == 'sample products'
    )
    print('D8 (frame >= 10 gives >= 3x):', 'PASS' if ok else 'FAIL')
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    out = ROOT / 'bench' / 'out'
    out.mkdir(parents=True, exist_ok=True)
    (out / 'gearbox_plant_rtf.json').write_text(
        json.dumps(
            {
                'rows': rows,
                'seconds': args.seconds,
                'repeats': args.repeats,
                'd8_pass': ok,
                'openblas_threads': os.environ.get('OPENBLAS_NUM_THREADS'),
                'loadavg': load,
                'machine': platform.machine(),
                'cpus': os.cpu_count(),
                'python': platform.python_version(),
            },
            indent=1,
        )
    )
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
