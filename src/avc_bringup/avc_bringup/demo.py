"""`./avc demo`: the main job: the four-node graph, lock-step, on a simulated plant.

By default it runs the paper's FIR benchmark (Eq. 18) through the ROS graph (plant, controller,
identifier and driver as separate processes) and prints the result table next to the same run
in-process, so the two can be compared number for number.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from avc_bringup import metrics
from avc_bringup.pipeline import METHODS, RunConfig, run
from avc_bringup.simulate import fmt_db, format_table


def build_parser() -> argparse.ArgumentParser:
    """Options of `./avc demo`."""
    p = argparse.ArgumentParser(prog='avc demo', description=__doc__.splitlines()[0])
    p.add_argument('--method', choices=METHODS, default='modified')
    p.add_argument('--duration', type=float, default=1.0, help='seconds of control')
    p.add_argument('--frame', type=int, default=100, help='samples per frame N')
    p.add_argument('--probe-variance', type=float, default=0.01)
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--in-process', action='store_true',
                   help='run the cores in one process only (no ROS graph)')
    p.add_argument('--timeout', type=float, default=300.0, help='wall-clock limit of the graph run')
    return p


def summary_rows(label: str, e: np.ndarray, d: np.ndarray, fs: float,
                 wall_s: float) -> list[tuple[str, object]]:
    """Result rows of one run from its error and disturbance."""
    t20 = metrics.time_to_db(e, d, fs)
    return [
        (f'{label}: attenuation (last 20 %)', fmt_db(metrics.attenuation_db(e, d))),
        (f'{label}: time to -20 dB', 'never' if t20 is None else f'{t20 * 1e3:.1f} ms'),
        (f'{label}: diverged', metrics.diverged(e, d)),
        (f'{label}: wall time', f'{wall_s:.1f} s (real-time factor '
                                f'{len(e) / fs / max(wall_s, 1e-9):.1f})'),
    ]


def main(argv: list[str] | None = None) -> int:
    """Run the demo; print the table; exit non-zero if the graph failed."""
    args = build_parser().parse_args(argv)
    cfg = RunConfig(method=args.method, duration_s=args.duration, frame=args.frame,
                    probe_variance=args.probe_variance, seed=args.seed)
    rows: list[tuple[str, object]] = [
        ('plant', cfg.plant), ('method', cfg.method), ('frame / taps', f'{cfg.frame} / {cfg.taps}'),
        ('probe variance', cfg.probe_variance), ('seed', cfg.seed),
    ]
    t0 = time.perf_counter()
    ref = run(cfg, progress=False)
    rows += summary_rows('in-process', ref.e, ref.d, cfg.fs, time.perf_counter() - t0)
    status = 0
    if not args.in_process:
        from avc_bringup.graph_run import run_graph

        t0 = time.perf_counter()
        graph = run_graph(cfg, timeout=args.timeout)
        wall = time.perf_counter() - t0
        rows += summary_rows('ROS graph', graph.e, graph.d, cfg.fs, wall)
        same = graph.e.shape == ref.e.shape and np.array_equal(graph.e, ref.e)
        rows.append(('graph == in-process (bit for bit)', same))
        status = 0 if same else 1
    print(format_table(rows))
    return status


if __name__ == '__main__':
    sys.exit(main())
