"""`./avc demo`: the main job: the four-node ROS 2 graph, lock-step, on the simulated gearbox.

By default it runs issue 4's closed loop through the graph (plant, controller, identifier and
driver as four processes, lock-step): the project's gearbox preset
(:func:`avc_bringup.presets.gearbox_run_config`: 500 rpm, 5 N m, sensor noise, tacho reference
at f_m, 2 f_m, 3 f_m, modified FxLMS with online S-hat after a 1 s pre-identification), 2 s of
control at 500 rpm, then a step to 1000 rpm and 2 s more. Every topic is recorded as a rosbag2
(MCAP) bag under ``bags/<name>/bag`` (node logs in ``bags/<name>/logs``). The same RunConfig
also runs in-process (the pipeline, about 1 s) and the two are compared bit for bit.

It prints the per-harmonic attenuation at the error sensors s3 and s4 on the last 0.5 s of each
speed segment (the issue's acceptance: >= 20 dB at f_m and 3 f_m, >= 30 dB at 2 f_m), the time
each segment took to meet it, divergence, the graph's real-time factor, the bag path and whether
the graph equals the in-process pipeline. Exit status: 0, or 1 if the graph failed or differs
from the pipeline, or 3 if it ran but missed the acceptance.

``--plant fir-benchmark`` runs the paper's FIR benchmark (Eq. 18) instead (the earlier demo).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from avc_bringup import metrics
from avc_bringup.pipeline import METHODS, PLANTS, RunConfig, run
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
                   help='samples per frame N (default: gearbox preset 150, fir 100)')
    p.add_argument('--rpm', type=float, default=None, help='gearbox: initial shaft speed [rpm]')
    p.add_argument('--step', default='2.0:1000',
                   help='gearbox: speed step TIME_S:RPM from the start of control, "none" for '
                   'none (default 2.0:1000)')
    p.add_argument('--probe-variance', type=float, default=None,
                   help='probe variance (default: gearbox preset 10 N^2, fir 0.01)')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--name', default=None,
                   help='bag name: the run is recorded in bags/NAME/ (default demo-PLANT-TIME)')
    p.add_argument('--no-bag', action='store_true', help='do not record a bag')
    p.add_argument('--no-compare', action='store_true',
                   help='do not run the in-process twin (no bit-identity check)')
    p.add_argument('--in-process', action='store_true',
                   help='run the cores in one process only (no ROS graph, no bag)')
    p.add_argument('--timeout', type=float, default=600.0,
                   help='wall-clock limit of the graph run [s]')
    return p


def whole_frames(cfg: RunConfig) -> RunConfig:
    """``cfg`` with duration_s rounded up so that pre-identification + control is whole
    frames (the graph runs whole frames only)."""
    import dataclasses
    total = cfg.preid_samples + cfg.control_samples
    frames = -(-total // cfg.frame)
    ctl = frames * cfg.frame - cfg.preid_samples
    return dataclasses.replace(cfg, duration_s=ctl / cfg.fs) if ctl != cfg.control_samples \
        else cfg


def make_config(args: argparse.Namespace) -> RunConfig:
    """The demo's RunConfig from the options."""
    if args.plant == 'fir-benchmark':
        cfg = RunConfig(method=args.method, duration_s=args.duration or 1.0,
                        frame=args.frame or 100, seed=args.seed,
                        probe_variance=0.01 if args.probe_variance is None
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


def speed_segments(cfg: RunConfig) -> list[tuple[float, float, float]]:
    """(rpm, start [s], end [s] of the acceptance window) per speed segment of the control
    phase: a segment's window ends at its end or 2 s after its start (issue 4: 'within 2 s'),
    whichever comes first; steps act at the next frame boundary, as in the pipeline."""
    from avc_bringup.presets import mesh_frequency_track
    n = cfg.control_samples
    track = np.asarray(mesh_frequency_track(cfg, n, TEETH))
    starts = [0, *[int(i) for i in np.nonzero(np.diff(track))[0] + 1]]
    ends = [*starts[1:], n]
    return [(float(track[a]) * 60.0 / TEETH, a / cfg.fs, min(b, a + round(2.0 * cfg.fs)) / cfg.fs)
            for a, b in zip(starts, ends, strict=True)]


def gearbox_rows(cfg: RunConfig, e: np.ndarray, d: np.ndarray) -> tuple[list[str], bool]:
    """Lines of the per-harmonic attenuation table and whether every entry meets issue 4."""
    from avc_bringup import spectra
    fs = cfg.fs
    lines = [f'attenuation [dB] at the error sensors, last {WINDOW_S} s of each window '
             f'(required: f_m >= {REQUIRED_DB[0]:g}, 2 f_m >= {REQUIRED_DB[1]:g}, '
             f'3 f_m >= {REQUIRED_DB[2]:g})',
             f'(converged after: end of the first {WINDOW_S} s window, hop 0.05 s, from which '
             f'every entry stays above its requirement; a line cancelled into the sensor noise '
             f'counts as attenuated down to the noise floor of e, not further)',
             f'  {"segment":<38} {"sensor":<6} {"f_m":>7} {"2 f_m":>7} {"3 f_m":>7}  '
             f'{"meets":<5}  {"converged after":>15}']
    all_ok = True
    req = np.asarray(REQUIRED_DB)
    for rpm, start, end in speed_segments(cfg):
        a, b = round(start * fs), round(end * fs)
        f_m = TEETH * rpm / 60.0
        if b - a < round(WINDOW_S * fs):
            lines.append(f'  {rpm:g} rpm ({start:.2f}-{end:.2f} s): shorter than the window')
            all_ok = False
            continue
        att = spectra.attenuation_db(e[:b], d[:b], fs, f_m, HARMONICS, WINDOW_S)  # (H, K)
        conv = None
        with np.errstate(all='ignore'):
            times, track = spectra.attenuation_vs_time(e[a:b], d[a:b], fs, f_m, HARMONICS,
                                                       window_s=WINDOW_S, hop_s=0.05)
        if len(times):
            conv = spectra.convergence_time(times, track, req)
        label = f'{rpm:g} rpm (f_m {f_m:.1f} Hz), {start:.2f}-{end:.2f} s'
        for k in range(att.shape[1]):
            ok = bool(np.all(att[:, k] >= req))
            all_ok &= ok
            vals = ' '.join(f'{v:7.1f}' for v in att[:, k])
            after = '' if k else ('not in window' if conv is None else f'{conv:.2f} s')
            lines.append(f'  {label if k == 0 else "":<38} s{3 + k:<5} {vals}  '
                         f'{"yes" if ok else "NO":<5}  {after:>15}')
    return lines, all_ok


def main(argv: list[str] | None = None) -> int:
    """Run the demo; print the table; exit non-zero if the graph failed."""
    args = build_parser().parse_args(argv)
    os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
    cfg = make_config(args)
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
    rows += [(f'{label}: diverged', diverged),
             (f'{label}: broadband attenuation (last 20 %)' + ('*' if gearbox else ''),
              fmt_db(None if diverged else metrics.attenuation_db(e, d)))]
    t20 = None if diverged else metrics.time_to_db(e, d, cfg.fs)
    if not gearbox:
        rows.append((f'{label}: time to -20 dB', 'never' if t20 is None else f'{t20 * 1e3:.1f} ms'))
    rows.append(('demo wall time', f'{time.perf_counter() - t_start:.1f} s'))
    print(format_table(rows))
    if gearbox and not diverged:
        lines, ok = gearbox_rows(cfg, e, d)
        print('* all lines: the harmonics 4-12 f_m, which the reference does not contain, '
              'dominate it')
        print('\n' + '\n'.join(lines))
        print(f'\nissue 4 acceptance ({label}): {"met" if ok else "NOT met"}')
        if not ok and status == 0:
            status = 3
    elif diverged and status == 0:
        status = 3
    return status


if __name__ == '__main__':
    sys.exit(main())
