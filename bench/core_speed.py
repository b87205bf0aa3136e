"""Speed of the modified-FxLMS controller + identifier cores (issue 2's speed acceptance).

    ./avc python bench/core_speed.py [--repeats 5] [--seconds 1.0] [--out bench/out]

For I x J x K = 1x1x1 and 2x2x2 and frames N = 1, 10, 100: default ControllerConfig and
IdentifierConfig (method 'modified', L_w = L_q = L_s = 32, LS Q, gate and watchdog on),
fs = 10 kHz. The cores run in closed loop with the FIR benchmark plant (Eq. 18 paths, scaled per
channel for MIMO) so that the gate opens and W adapts as in a real run, but only the four core
calls (identifier.probe, controller.control, identifier.update, controller.update) are timed.
Each repeat builds fresh cores; the table gives the median (and min / max) samples/s of
``--repeats`` repeats after one untimed warm-up run (which also compiles / loads any JIT
kernels). Writes core_speed.json into --out.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import numpy as np

from avc_bringup.pipeline import RunConfig, build_cores

SHAPES = ((1, 1, 1), (2, 2, 2))
FRAMES = (1, 10, 100)
#: Issue 2's acceptance for 2x2x2 [samples/s] by frame size.
TARGETS = {1: 20_000.0, 100: 1_000_000.0}


def mimo_options(i: int, j: int, k: int) -> dict[str, Any]:
    """FIR-benchmark paths for I x J x K: Eq. 18's P and S, each path scaled in [0.5, 1.5)."""
    from gear_plant_sim.fir_benchmark import P_EQ18, S_EQ18

    rng = np.random.default_rng(0)
    p = P_EQ18 * (0.5 + rng.random((k, i, 1)))
    s = S_EQ18 * (0.5 + rng.random((k, j, 1)))
    return {'primary': p, 'secondary': s}


def time_cores(shape: tuple[int, int, int], frame: int, samples: int,
               open_loop: bool = False) -> dict[str, float]:
    """One run of ``samples``; returns samples/s of the cores and the fraction of frames with
    the gate open (W adapting).

    Closed loop (default): the plant and the drive run between the timed core calls (their
    time is not counted; they do evict the cores' data and code from the CPU caches, as in a
    real run). Open loop: the cores alone on a white reference and a white error of 1e-3
    (the earlier measurement of bench/paper_benchmark.py).
    """
    i, j, k = shape
    cfg = RunConfig(method='modified', frame=frame, duration_s=samples / 10_000.0,
                    plant_options=mimo_options(i, j, k))
    cores = build_cores(cfg)
    plant, ctl, ident, drive = cores.plant, cores.controller, cores.identifier, cores.drive
    rng = np.random.default_rng(1)
    xs = rng.standard_normal((samples, i)) if open_loop else None
    es = 1e-3 * rng.standard_normal((samples, k)) if open_loop else None
    clock = time.perf_counter
    busy = 0.0
    open_frames = frames = 0
    for a in range(0, samples, frame):
        m = min(frame, samples - a)
        x = xs[a:a + m] if xs is not None else plant.reference(m)
        t0 = clock()
        v = ident.probe(m)
        out = ctl.control(x, ident.s_hat)
        t1 = clock()
        e = es[a:a + m] if es is not None else plant.step(drive.drive(out.y, v)).error
        t2 = clock()
        io = ident.update(e, v, out.q)
        ctl.update(e, io.e_w, io.e_s)
        busy += (t1 - t0) + (clock() - t2)
        frames += 1
        open_frames += bool(ctl.supervisor.open.any())
    return {'samples_per_s': samples / busy, 'gate_open_fraction': open_frames / frames}


def measure(repeats: int, seconds: float, shapes: tuple[tuple[int, int, int], ...] = SHAPES,
            frames: tuple[int, ...] = FRAMES, open_loop: bool = False) -> list[dict[str, Any]]:
    """The table rows: median / min / max samples/s of ``repeats`` runs per shape and frame."""
    samples = round(seconds * 10_000)
    rows = []
    for shape in shapes:
        for frame in frames:
            time_cores(shape, frame, min(samples, 20 * frame + 200), open_loop)  # warm-up
            runs = [time_cores(shape, frame, samples, open_loop) for _ in range(repeats)]
            rates = [r['samples_per_s'] for r in runs]
            label = 'x'.join(map(str, shape))
            target = TARGETS.get(frame) if shape == (2, 2, 2) else None
            rows.append({'shape': label, 'frame': frame, 'taps': 32, 'samples': samples,
                         'loop': 'open' if open_loop else 'closed',
                         'repeats': repeats, 'median_samples_per_s': statistics.median(rates),
                         'min_samples_per_s': min(rates), 'max_samples_per_s': max(rates),
                         'gate_open_fraction': runs[0]['gate_open_fraction'],
                         'target_samples_per_s': target,
                         'meets_target': None if target is None
                         else statistics.median(rates) >= target})
    return rows


def print_table(rows: list[dict[str, Any]]) -> None:
    """The rows as a fixed-width table."""
    print(f"{'shape':6} {'N':>4} {'median/s':>11} {'min/s':>11} {'max/s':>11} {'gate':>5} "
          f"{'target':>10}")
    for r in rows:
        target = '' if r['target_samples_per_s'] is None else (
            f"{r['target_samples_per_s']:>8.0f} {'ok' if r['meets_target'] else 'NO'}")
        print(f"{r['shape']:6} {r['frame']:>4} {r['median_samples_per_s']:>11.0f} "
              f"{r['min_samples_per_s']:>11.0f} {r['max_samples_per_s']:>11.0f} "
              f"{r['gate_open_fraction']:>5.2f} {target:>10}")


def main() -> int:
    """Measure, print the table, write the JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--repeats', type=int, default=5, help='timed runs per case (median)')
    ap.add_argument('--seconds', type=float, default=1.0, help='signal per run [s at 10 kHz]')
    ap.add_argument('--frames', type=int, nargs='+', default=list(FRAMES))
    ap.add_argument('--open-loop', action='store_true',
                    help='cores alone on white x and e (no plant between the calls)')
    ap.add_argument('--out', type=Path, default=Path('bench/out'))
    args = ap.parse_args()
    if args.repeats < 3:
        ap.error('--repeats must be >= 3 (the table reports medians)')
    load = os.getloadavg()
    rows = measure(args.repeats, args.seconds, frames=tuple(args.frames),
                   open_loop=args.open_loop)
    print_table(rows)
    print(f'load average at start: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} '
          f'({os.cpu_count()} CPUs)')
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / 'core_speed.json'
    report = {'rows': rows, 'load_average': load, 'cpus': os.cpu_count(),
              'python': platform.python_version(), 'numpy': np.__version__}
    path.write_text(json.dumps(report, indent=2) + '\n')
    print(f'wrote {path}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
