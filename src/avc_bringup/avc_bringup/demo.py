"""`./avc demo`: the main job: the four-node ROS 2 graph, lock-step, on the simulated gearbox.

By default it runs the gearbox closed loop through the graph (plant, controller, identifier and
driver as four processes, lock-step): the project's gearbox preset
(:func:`avc_bringup.presets.gearbox_run_config`: 500 rpm, 5 N m, sensor noise, tacho
reference at every mesh order below the 4.5 kHz cut-off, modified FxLMS with the Newton step,
online S-hat after a 1 s pre-identification, the energy-weighted probe), 2 s of control at
500 rpm, then a step to 1000 rpm and 2 s more. Every topic is recorded as a rosbag2 (MCAP) bag
under ``bags/<name>/bag`` (node logs in ``bags/<name>/logs``). The same RunConfig also runs
in-process (the pipeline) and the two are compared bit for bit.

It prints the overall attenuation at the error sensors s3 and s4 on the last 0.5 s of each
speed segment against the physical limit (avc_bringup.gearbox_report, avc_bringup.limit), the
order table of each segment, the run's parameters and timing, the bag path, whether the graph
equals the in-process pipeline, and the acceptance of issue 14 (overall >= 15 dB, every fully
controlled order >= 20 dB, converged within 2 s) and of issue 4 (f_m / 2 f_m / 3 f_m >= 20 /
30 / 20 dB). ``--json PATH`` writes the figures. Exit status: 0, or 1 if the graph failed or
differs from the pipeline; else the rule of every command (avc_bringup.run_summary.outcome):
4 the loop diverged, 5 it did not control (< 1 dB at every sensor); and 6 if it controlled
below the acceptance figures it prints (the gearbox).

``--plant fir-benchmark`` runs the paper's FIR benchmark (Eq. 18) instead (the earlier demo).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from avc_bringup import metrics
from avc_bringup.graph_params import whole_frames
from avc_bringup.pipeline import METHODS, PLANTS, RunConfig, run
from avc_bringup.run_summary import EXIT_NOT_MET, outcome
from avc_bringup.simulate import fmt_db, format_table

#: Issue 4's minimum attenuation [dB] at f_m, 2 f_m, 3 f_m.
REQUIRED_DB = (20.0, 30.0, 20.0)
HARMONICS = (1, 2, 3)
TEETH = 28
WINDOW_S = 0.5


def build_parser() -> argparse.ArgumentParser:
    """Options of `./avc demo`."""
    p = argparse.ArgumentParser(prog='avc demo', description=__doc__.splitlines()[0])
    p.add_argument('--plant', choices=PLANTS, default='gearbox',
                   help='simulated plant (default gearbox; fir-benchmark: the paper\'s Eq. 18)')
    p.add_argument('--method', choices=METHODS, default='modified')
    p.add_argument('--duration', type=float, default=None,
                   help='seconds of control (default: gearbox 4 = 2 s per speed, fir 1); '
                   'rounded up to whole frames')
    p.add_argument('--frame', type=int, default=None,
                   help='samples per frame N (default: gearbox preset 300, fir 100)')
    p.add_argument('--rpm', type=float, default=None, help='gearbox: initial shaft speed [rpm]')
    p.add_argument('--step', default='2.0:1000',
                   help='gearbox: speed step TIME_S:RPM from the start of control, "none" for '
                   'none (default 2.0:1000)')
    p.add_argument('--probe-variance', type=float, default=None,
                   help='probe variance (default: gearbox preset 100 N^2, fir 0.001 as the '
                   'fir-benchmark graph and simulate)')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--name', default=None,
                   help='bag name: the run is recorded in bags/NAME/ (default demo-PLANT-TIME)')
    p.add_argument('--no-bag', action='store_true', help='do not record a bag')
    p.add_argument('--no-compare', action='store_true',
                   help='do not run the in-process twin (no bit-identity check)')
    p.add_argument('--in-process', action='store_true',
                   help='run the cores in one process only (no ROS graph, no bag)')
    p.add_argument('--json', default=None, metavar='PATH',
                   help='gearbox: write the figures (per segment: overall_attenuation_db, '
                   'limit_db, orders, probe_gain_db_drop, max_drive_n; diverged) as JSON')
    p.add_argument('--timeout', type=float, default=600.0,
                   help='wall-clock limit of the graph run [s]')
    return p


def make_config(args: argparse.Namespace) -> RunConfig:
    """The demo's RunConfig from the options."""
    if args.plant == 'fir-benchmark':
        cfg = RunConfig(method=args.method, duration_s=args.duration or 1.0,
                        frame=args.frame or 100, seed=args.seed,
                        probe_variance=RunConfig.probe_variance if args.probe_variance is None
                        else args.probe_variance)
        return whole_frames(cfg)
    from avc_bringup.presets import gearbox_run_config
    over: dict[str, Any] = {'method': args.method, 'seed': args.seed}
    steps: tuple[tuple[float, float], ...] = ()
    if args.step and args.step.lower() != 'none':
        try:
            t, rpm = (float(v) for v in args.step.split(':'))
        except ValueError:
            raise SystemExit(f'avc demo: --step must be TIME_S:RPM or none, got '
                             f'{args.step!r}') from None
        steps = ((t, rpm),)
    over['speed_steps'] = steps
    over['duration_s'] = args.duration or (4.0 if steps else 2.0)
    if args.frame:
        over['frame'] = args.frame
    if args.probe_variance is not None:
        over['probe_variance'] = args.probe_variance
    if args.rpm is not None:
        over['plant_options'] = {'rpm': args.rpm}
    return whole_frames(gearbox_run_config(**over))


def checked_config(args: argparse.Namespace) -> RunConfig:
    """:func:`make_config`, every value checked before anything runs (the run's fields, the
    controller's and the identifier's declared ranges, the simulated time's cap).

    :raises ValueError: naming the bad value.
    """
    from avc_bringup.simulate import MAX_SIMULATED_S
    from avc_common.config import validate
    if args.duration is not None and not 0 < args.duration <= MAX_SIMULATED_S:
        raise ValueError(f'--duration {args.duration:g}: must be > 0 and at most '
                         f'{MAX_SIMULATED_S:g} s (the cap on simulated time)')
    cfg = make_config(args)
    cfg.validate()
    validate(cfg.controller_config())
    validate(cfg.identifier_config())
    return cfg


def main(argv: list[str] | None = None) -> int:
    """Run the demo; print the table; exit non-zero if the graph failed."""
    args = build_parser().parse_args(argv)
    os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
    try:
        cfg = checked_config(args)
    except ValueError as err:  # (ConfigError is a ValueError)
        print(f'avc demo: error: {err}', file=sys.stderr)
        return 2
    gearbox = cfg.plant == 'gearbox'
    rows: list[tuple[str, object]] = [
        ('plant', cfg.plant), ('method', cfg.method),
        ('frame N / taps L_s', f'{cfg.frame} / {cfg.taps}'),
        ('pre-identification + control', f'{cfg.preid_s:g} s + {cfg.duration_s:g} s '
                                         f'(simulated)'),
        ('probe variance', cfg.probe_variance), ('seed', cfg.seed)]
    if gearbox:
        rpm0 = cfg.plant_options.get('rpm')
        steps = ', '.join(f'{rpm:g} rpm at {t:g} s' for t, rpm in cfg.speed_steps) or 'none'
        rows += [('speed', f'{rpm0:g} rpm; steps: {steps}'),
                 ('sensor noise std', f'{cfg.plant_options.get("noise_std")} m/s^2')]
    status = 0
    t_start = time.perf_counter()
    ref = None
    if args.in_process or not args.no_compare:
        t0 = time.perf_counter()
        ref = run(cfg, progress=False)
        rows.append(('in-process pipeline wall time', f'{time.perf_counter() - t0:.1f} s'))
    result: Any = ref
    label = 'in-process'
    if not args.in_process:
        from avc_bringup.graph_run import GraphRunError, run_graph
        label = 'ROS graph'
        record_dir = None
        if not args.no_bag:
            name = args.name or f'demo-{cfg.plant}-{time.strftime("%Y%m%d-%H%M%S")}'
            record_dir = Path(os.environ.get('AVC_ROOT', '.')) / 'bags' / name
        print(f'[demo] {cfg.plant}: running the 4-process lock-step graph '
              f'({cfg.preid_s + cfg.duration_s:g} s simulated)...', file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        try:
            result = run_graph(cfg, record_dir=record_dir, timeout=args.timeout)
        except GraphRunError as err:
            print(format_table(rows))
            print(f'\nROS graph FAILED after {time.perf_counter() - t0:.1f} s: {err}')
            return 1
        wall = time.perf_counter() - t0
        sim = (cfg.preid_samples + cfg.control_samples) / cfg.fs
        rtf = result.real_time_factor
        rows += [('graph wall time (start-up included)', f'{wall:.1f} s (real-time factor '
                                                         f'{sim / wall:.2f})'),
                 ('graph real-time factor (lock-step, steady)',
                  'n/a' if rtf is None else f'{rtf:.2f}'),
                 ('graph frame round trip p50 / p99',
                  'n/a' if not result.round_trip_ms else
                  f'{result.round_trip_ms[0]:.2f} / {result.round_trip_ms[1]:.2f} ms'),
                 ('bag', str(result.bag) if result.bag else 'not recorded')]
        if ref is not None:
            from avc_bringup.graph_run import same_signals
            same = same_signals(result, ref, ('x', 'e', 'd', 'e_w', 'y', 'v', 'u', 's_hat'))
            identical = all(same.values())
            rows.append(('graph == in-process pipeline (bit for bit)',
                         'yes (x, e, d, e_w, y, v, u, S-hat)' if identical else
                         'NO: ' + ', '.join(k for k, v in same.items() if not v)))
            if not identical:
                status = 1
    e, d = result.e, result.d
    diverged = bool(result.diverged)
    if not gearbox:
        rows += [(f'{label}: diverged', diverged),
                 (f'{label}: attenuation (last 20 %, positive = reduced)',
                  fmt_db(None if diverged else metrics.attenuation_db(e, d)))]
        t20 = None if diverged else metrics.time_to_db(e, d, cfg.fs)
        rows.append((f'{label}: time to 20 dB', 'never' if t20 is None else f'{t20 * 1e3:.1f} ms'))
    rows.append(('demo wall time', f'{time.perf_counter() - t_start:.1f} s'))
    if not gearbox:
        print(format_table(rows))
        if status:
            return status
        status, reason = outcome(diverged, None if diverged else [metrics.attenuation_db(e, d)])
        if status:
            print(f'{label}: {reason} (exit {status})')
        return status
    from avc_bringup import gearbox_report as gr
    report = gr.gearbox_report(cfg, result)
    ok, fails = gr.acceptance(report)
    first3 = first3_rows(cfg, e, d) if not diverged else []
    ok3 = bool(first3) and all(line.endswith('yes') for line in first3[1:])
    print('\n'.join(gr.format_report(report)) if not diverged else f'{label}: DIVERGED')
    print()
    print(format_table(rows + [(f'{label}: diverged', diverged)]))
    if first3:
        print('\n' + '\n'.join(first3))
    if args.json:
        report['run'] = {'label': label, 'graph_equals_pipeline': status == 0 and ref is not None
                         and not args.in_process, 'params': cfg.to_dict()}
        Path(args.json).write_text(json.dumps(report, indent=1, default=float))
    print(f'\nacceptance ({label}; issue 14: overall >= {gr.REQUIRED_OVERALL_DB:g} dB at s3 and '
          f's4, every fully controlled order >= {gr.REQUIRED_ORDER_DB:g} dB where it stands '
          f'>= {gr.ORDER_ABOVE_FLOOR_DB:g} dB above the floor, converged within '
          f'{gr.CONVERGE_WITHIN_S:g} s, drive below {gr.U_MAX:g} N): '
          f'{"met" if ok else "NOT met"}' + ('' if ok else ': ' + '; '.join(fails)))
    print(f'issue 4 (f_m / 2 f_m / 3 f_m >= 20 / 30 / 20 dB): {"met" if ok3 else "NOT met"}')
    if status:
        return status
    status, reason = outcome(diverged, gr.final_overall_db(report))
    if not status and not (ok and ok3):
        status, reason = EXIT_NOT_MET, 'controlled, below the acceptance figures above'
    if status:
        print(f'{label}: {reason} (exit {status})')
    return status


def first3_rows(cfg: RunConfig, e: np.ndarray, d: np.ndarray) -> list[str]:
    """Issue 4's check: f_m, 2 f_m, 3 f_m at s3/s4 in each segment's last 0.5 s."""
    from avc_bringup import spectra
    from avc_bringup.gearbox_report import segments
    lines = ['issue 4 lines [dB] (f_m, 2 f_m, 3 f_m; required 20 / 30 / 20):']
    for rpm, a, b in segments(cfg, len(e)):
        if b - a < round(WINDOW_S * cfg.fs):
            continue
        att = spectra.attenuation_db(e[:b], d[:b], cfg.fs, TEETH * rpm / 60.0, HARMONICS,
                                     WINDOW_S)
        for k in range(att.shape[1]):
            good = bool(np.all(att[:, k] >= np.asarray(REQUIRED_DB)))
            lines.append(f'  {rpm:g} rpm s{3 + k}: ' + ' / '.join(f'{v:.1f}' for v in att[:, k])
                         + f'  {"yes" if good else "NO"}')
    return lines


if __name__ == '__main__':
    sys.exit(main())
