"""Robustness tables of issue 7: secondary-path changes on the FIR benchmark and on the gearbox,
and a fault table.

    ./avc python bench/robustness.py                         # everything (the acceptance, N = 1)
    ./avc python bench/robustness.py --only fir --frame 10   # one section; N = 10
    ./avc python bench/robustness.py --skip-gearbox --skip-faults --seeds 3
    ./avc python bench/robustness.py --only faults           # the fault table alone (< 1 s)

**FIR** (scenarios x methods x sigma^2 over seeds 0..9, bench/fir_runs.py): the paper's FIR
benchmark, 2 s runs, a change of the secondary path at 1 s ('sign-flip': -S, 'delay6': 6 extra
samples of delay, 'gain0.3', 'gain3'), fs = 10 kHz, L = 32, mu_w = 0.01, N = 1 (the paper's
per-sample form) unless ``--frame``; methods 'modified' (the default configuration, with the
robustness mechanisms of docs/ALGORITHM.md) and 'modified-plain' (the paper's algorithm as
printed). Per cell: diverged runs (the pipeline's rule: non-finite e, |e| > 1000 max|d|, or
run away against the drive limit, avc_common.runaway), stuck runs (|u| at the 200 N limit over
the last 0.5 s), attenuation over the 0.2 s before the change and over the last
0.5 s (10 log10 of d^2/e^2, positive = reduced), and the re-convergence time: from the change
to the end of the first 10 ms window from which every later window has at least 20 dB of
attenuation (fir_runs.reconverge_s). Median / worst over the seeds, a failed run counted as the
worst. Acceptance: 'modified', 0 diverged, worst >= 40 dB over the last 0.5 s, in every cell.
(Tables made before 2026-12-22 give 10 log10 of e^2/d^2: the same numbers, negative.)

**Gearbox** (bench/gearbox_gain_step.py, imported when it is there): the default gearbox
configuration with a change of both actuators' force constant (x 0.3, x 3, sign flip) at 2 s of
4.1 s of control; attenuation per line f_m / 2 f_m / 3 f_m (the smaller of s3 / s4).

**Faults** (:data:`FAULTS`, each a function returning {fault, outcome, time_to_safe_drive_s,
messages_lost}): in process, on the nodes' own cores and joins with a simulated clock (no ROS):
malformed frames into the controller's joins, a non-finite control frame and an E-stop into the
drive core, and the driver node's watchdog with the control frames stopped or interrupted.
Multi-process faults (``--multi-process``, :data:`MULTI_PROCESS_FAULTS`, avc_bringup.faults:
the runs of test/test_fault_restart.py and test/test_fault_netns.py): each node of the
free-running loopback rig SIGKILLed and restarted, and the link between a rig host and a
controller host (two network namespaces) cut for 1.5 s; node logs under bench/out/faults/.

Writes bench/out/robustness.json (tables, every run, the fault rows). At most two worker
processes (``--jobs``).
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import pathlib
import time
from collections.abc import Callable, Sequence
from types import SimpleNamespace
from typing import Any

import numpy as np
from fir_runs import (
    CHANGE_SCENARIOS,
    ROOT,
    SCENARIOS,
    Job,
    change_figures,
    make_jobs,
    map_jobs,
    median_worst,
    method_variances,
    run_figures,
    run_job,
)

from actuator_driver.drive import DriveConfig, DriveCore
from avc_common.frames import frame_to_cdr
from avc_common.join import FrameJoin

SECTIONS = ('fir', 'gearbox', 'faults')
FaultRow = dict[str, Any]
FaultScenario = Callable[[], FaultRow]
#: The acceptance: every cell of the default method at or above this over the last 0.5 s.
ACCEPT_DB = 40.0


# -- FIR benchmark -----------------------------------------------------------------------------
def fir_one(job: Job, before_s: float = 0.2, level_db: float = 20.0) -> dict[str, Any]:
    """One FIR run: the scan's figures plus before / after / re-convergence."""
    cfg, res, ctl = run_job(job)
    row = run_figures(job[0], cfg, res, ctl)
    row.update(change_figures(job[0], cfg, res, before_s, level_db, row['gate_opened_s']))
    return row


def fir_summary(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Counts and median / worst figures of one (scenario, method, sigma^2) cell."""
    b_med, b_worst = median_worst((r['attenuation_before_db'] for r in rows), False)
    a_med, a_worst = median_worst((r['attenuation_after_db'] if not r['failed'] else None
                                   for r in rows), False)
    t_med, t_worst = median_worst(r['reconverge_s'] for r in rows)
    reopened = [r['gate_reopened_s'] for r in rows if r['gate_reopened_s'] is not None]
    return {'runs': len(rows), 'diverged': sum(r['diverged'] for r in rows),
            'stuck': sum(r['stuck_at_clip'] for r in rows),
            'not_reconverged': sum(r['reconverge_s'] is None for r in rows),
            'before_median_db': b_med, 'before_worst_db': b_worst,
            'after_median_db': a_med, 'after_worst_db': a_worst,
            'reconverge_median_s': t_med, 'reconverge_worst_s': t_worst,
            'gate_reopened_median_s': float(np.median(reopened)) if reopened else None,
            'watchdog_resets': sum(r['watchdog_resets'] for r in rows)}


def _db(v: float | None) -> str:
    return '–' if v is None or not np.isfinite(v) else f'{v:.0f}'


def _s(v: float | None) -> str:
    return '–' if v is None or not np.isfinite(v) else f'{v:.3f}'


def fir_section(args: argparse.Namespace) -> dict[str, Any]:
    """Run and print the FIR table."""
    scenarios, methods = args.scenario or list(CHANGE_SCENARIOS), args.method
    variances = args.variance or [0.001, 0.01, 0.1]
    seeds = list(range(args.seeds))
    jobs = make_jobs(scenarios, methods, variances, seeds, args.frame)
    t0 = time.perf_counter()
    rows = map_jobs(functools.partial(fir_one, before_s=args.before_s, level_db=args.level_db),
                    jobs, args.jobs)
    wall = time.perf_counter() - t0
    print(f'\nFIR benchmark, change at 1 s of 2 s, N = {args.frame}, seeds 0..{args.seeds - 1}: '
          f'attenuation [dB] over the {args.before_s} s before the change and the last 0.5 s, '
          f'time to re-converge to {args.level_db:g} dB [s after the change]; median / worst '
          '(– : a run failed, or did not re-converge)\n')
    print('| change | method | σ² | diverged | stuck | before | after | re-converge |')
    print('|---|---|---|---|---|---|---|---|')
    table = []
    for sc in scenarios:
        for m in methods:
            for v in method_variances(m, variances):
                cell = [r for r in rows if (r['scenario'], r['method'], r['variance'])
                        == (sc, m, v)]
                s = {'scenario': sc, 'method': m, 'variance': v, **fir_summary(cell)}
                table.append(s)
                print(f"| {sc} | {m} | {v:g} | {s['diverged']}/{s['runs']} | "
                      f"{s['stuck']}/{s['runs']} | {_db(s['before_median_db'])} / "
                      f"{_db(s['before_worst_db'])} | {_db(s['after_median_db'])} / "
                      f"{_db(s['after_worst_db'])} | {_s(s['reconverge_median_s'])} / "
                      f"{_s(s['reconverge_worst_s'])} |")
    default = [s for s in table if s['method'] == 'modified' and s['scenario'] in CHANGE_SCENARIOS]
    met = bool(default) and all(s['diverged'] == 0 and s['stuck'] == 0 and s['after_worst_db']
                                is not None and s['after_worst_db'] >= ACCEPT_DB
                                for s in default)
    n_runs = sum(s['runs'] for s in default)
    n_div = sum(s['diverged'] for s in default)
    if default:
        print(f"\nacceptance (default 'modified': 0 diverged, >= {ACCEPT_DB:g} dB over the last "
              f"0.5 s): {'met' if met else 'NOT met'} ({n_div} of {n_runs} runs diverged); "
              f'wall {wall:.0f} s on {args.jobs} worker(s)')
    return {'frame': args.frame, 'seeds': seeds, 'before_s': args.before_s,
            'level_db': args.level_db, 'acceptance_met': met if default else None,
            'table': table, 'runs': rows, 'wall_s': wall}


# -- gearbox -----------------------------------------------------------------------------------
def _gearbox_one(job: tuple[str, int]) -> dict[str, Any]:
    from gearbox_gain_step import gearbox_gain_step_runs
    return gearbox_gain_step_runs(job[0], [job[1]])[0]


def gearbox_section(args: argparse.Namespace) -> dict[str, Any]:
    """The gearbox rows from bench/gearbox_gain_step.py, or a 'not available' line."""
    try:
        import gearbox_gain_step as gb
    except ImportError as err:  # the module, or the pipeline's gearbox gain change, not there
        print(f'\ngearbox: not available ({err})')
        return {'available': False, 'reason': str(err)}
    changes = args.gearbox_change or list(gb.CHANGES)
    seeds = list(range(args.gearbox_seeds))
    t0 = time.perf_counter()
    try:
        runs = map_jobs(_gearbox_one, [(c, s) for c in changes for s in seeds], args.jobs)
    except Exception as err:  # another section's failure must not lose the others
        print(f'\ngearbox: failed ({type(err).__name__}: {err})')
        return {'available': True, 'error': f'{type(err).__name__}: {err}'}
    wall = time.perf_counter() - t0
    print(f'\ngearbox, default configuration, actuator gain change at {gb.CHANGE_AT_S} s of '
          f'{gb.DURATION_S} s of control, seeds 0..{len(seeds) - 1}: attenuation [dB] '
          'f_m / 2 f_m / 3 f_m (smaller of s3 / s4), median (worst) over the runs that had not '
          'diverged by then; re-converged: all lines '
          f'back above {" / ".join(f"{r:g}" for r in gb.REQUIRED)} dB (bench/gearbox_gain_step.py)'
          '\n')
    print('| change | diverged | before | after | re-converged ≤ 2 s | re-converge median / '
          'worst |')
    print('|---|---|---|---|---|---|')
    table = []

    def lines(med: list[float], worst: list[float]) -> str:
        return f"{' / '.join(map(_db, med))} ({' / '.join(map(_db, worst))})" if med else '–'

    for change in changes:
        rows = [r for r in runs if r['change'] == change]
        s = gb.summary_rows(change, rows)
        table.append(s)
        early = s.get('diverged_before_change')
        print(f"| {change} | {s['diverged']}/{s['runs']}"
              f"{'' if early is None else f' ({early} before the change)'} | "
              f"{lines(s['before_median_db'], s['before_worst_db'])} | "
              f"{lines(s['after_median_db'], s['after_worst_db'])} | "
              f"{s['reconverged_within_2s']}/{s['runs']} | {_s(s['reconverge_s_median'])} / "
              f"{_s(s['reconverge_s_worst'])} |")
    return {'available': True, 'change_at_s': gb.CHANGE_AT_S, 'duration_s': gb.DURATION_S,
            'seeds': seeds, 'table': table, 'runs': runs, 'wall_s': wall}


# -- faults ------------------------------------------------------------------------------------
FAULT_N = 100  # samples per frame (the rig graph, fir-benchmark-rig)
FAULT_FS = 10_000.0


def _fault_row(fault: str, outcome: str, time_to_safe_drive_s: float | None,
               messages_lost: int | None, **detail: Any) -> FaultRow:
    return {'fault': fault, 'outcome': outcome, 'time_to_safe_drive_s': time_to_safe_drive_s,
            'messages_lost': messages_lost, 'detail': detail}


def fault_malformed_frames() -> FaultRow:
    """The controller node's two joins (control: reference + estimate; update: error +
    error_w) fed 20 valid lock-step frames with the faults of test/test_faults.py in between."""
    n, fs, frames = 10, FAULT_FS, 20
    control = FrameJoin(frame_size=n, fs=fs).add_input('reference', 1).add_input('estimate',
                                                                                  None)
    update = FrameJoin(frame_size=n, fs=fs).add_input('error', 1).add_input('error_w', 2)
    joins = {'reference': control, 'estimate': control, 'error': update, 'error_w': update}
    order: list[int] = []
    x = np.sin(2 * np.pi * 500 * np.arange(frames * n) / fs)[:, None]

    def frame(k: int, channels: int = 1, length: int = n, rate: float = fs,
              bad: float | None = None) -> bytes:
        data = np.tile(x[k * n:k * n + length], (1, channels))
        if bad is not None:
            data[length // 2, 0] = bad
        return frame_to_cdr(data, k * n, rate)

    faults: dict[int, list[tuple[str, bytes]]] = {
        1: [('reference', frame(1, channels=2))], 2: [('reference', frame(2, length=n - 3))],
        3: [('reference', frame(3, rate=8000.0))], 4: [('error_w', frame(4, 2, bad=np.nan))],
        5: [('error', frame(5, bad=np.inf))],
        # duplicate: other samples (the same samples are a re-send, a repeat the join drops)
        7: [('reference', frame_to_cdr(2.0 * x[6 * n:7 * n], 6 * n, fs))],
        8: [('reference', frame(5))],                                              # stale
        9: [('error', frame(9)[:-13])],                                            # truncated
        10: [('reference', frame_to_cdr(x[:n], 10 * n + 3, fs))],                  # off grid
        11: [('error', frame(11 + 12))]}                                           # far ahead
    sent = sum(len(f) for f in faults.values())
    for k in range(frames):
        for name, raw in faults.get(k, []):
            joins[name].offer(name, raw)
        order += [j for j, _ in control.offer('estimate', SimpleNamespace(first_sample=k * n))]
        order += [j for j, _ in control.offer('reference', frame(k))]
        update.offer('error', frame(k))
        update.offer('error_w', frame(k, 2))
    refused = control.refused + update.refused
    in_order = order == [k * n for k in range(frames)] and update.joined == frames
    reasons = ', '.join(f'{r} {c}' for r, c in refused.items() if c)
    return _fault_row('malformed frames into the controller (channels, length, rate, NaN, Inf, '
                      'duplicate, stale, truncated CDR, off grid, far ahead)',
                      f'{sum(refused.values())} of {sent} refused ({reasons}); every valid frame '
                      f'{"joined in order" if in_order else "NOT joined in order"}', 0.0,
                      frames - min(len(order), update.joined), refused=dict(refused),
                      valid_frames=frames)


def fault_nonfinite_control() -> FaultRow:
    """A control frame with a NaN into the drive core."""
    core = DriveCore(DriveConfig(), 1, FAULT_FS)
    y = np.full((FAULT_N, 1), 10.0)
    bad = y.copy()
    bad[FAULT_N // 2, 0] = np.nan
    out = [core.drive(f) for f in (y, bad, y)]
    zeroed = bool(np.all(out[1] == 0))
    resumed = bool(np.array_equal(out[2], y))
    return _fault_row('non-finite value in a control frame (drive core)',
                      f'{"the whole frame zeroed" if zeroed else "NOT zeroed"}, counted '
                      f'(non-finite frames {core.counters.nonfinite_frames}); the next frame '
                      f'{"driven" if resumed else "NOT driven"}', 0.0, 1)


def fault_estop() -> FaultRow:
    """An emergency stop while the drive is at 100 N: zeros from the next frame, latched."""
    core = DriveCore(DriveConfig(), 1, FAULT_FS)
    y = np.full((FAULT_N, 1), 100.0)
    core.drive(y)
    core.emergency_stop()
    after = [core.drive(y) for _ in range(5)]
    latched = all(np.all(u == 0) for u in after)
    core.reset()
    back = bool(np.array_equal(core.drive(y), y))
    return _fault_row('emergency stop (drive core)',
                      f'{"zero from the next frame, latched" if latched else "NOT zero"}; '
                      f'{"driven again after reset" if back else "NOT driven after reset"}',
                      FAULT_N / FAULT_FS, 0, note='the frame already out is not recalled: '
                      'at most one frame (N / fs)')


def watchdog_run(lost: Callable[[int], bool], loss_from: int = 150, frames: int = 220
                 ) -> dict[str, Any]:
    """The driver node's watchdog and the bridge's miss policy on a simulated clock.

    A model of ``actuator_driver.driver_node`` (free-running, N = 100, the hardware timeout
    ``HARDWARE_WATCHDOG_S``, checked every ``WATCHDOG_PERIOD_S``, armed after
    ``watchdog_arm_frames`` drive frames; its FrameJoin and DriveCore themselves) fed by
    reference frame k at t_k = k N / fs, probe and control frame k 1 ms later (control only where
    ``lost(k)`` is false), and of ``bridge_node``, which takes drive[k] 1.5 ms after reference
    k + 1 and, when it is missing, holds the last frame for ``max_held_frames`` frames, then
    writes zeros.

    :return: the first driver and bridge (actuator) frames from which every frame is zero
        (None: never), the watchdog trip [s after reference ``loss_from``], from the loss until
        the actuators' drive is zero for good the control frames lost (``lost``) and the ones
        that arrived but never reached the drive (refused by the join or overridden by the
        fault), the join's refusals, and the bridge's frames that were non-zero again after a
        zero one (with their peak [N]).
    """
    from actuator_driver.bridge_node import BridgeNodeConfig
    from actuator_driver.driver_node import WATCHDOG_PERIOD_S, DriverNodeConfig
    from avc_bringup.launcher import HARDWARE_WATCHDOG_S

    n, fs = FAULT_N, FAULT_FS
    period = n / fs
    timeout, arm = HARDWARE_WATCHDOG_S, DriverNodeConfig().watchdog_arm_frames
    held_max = BridgeNodeConfig().max_held_frames
    core = DriveCore(DriveConfig(watchdog_timeout_s=timeout), 1, fs)
    join = FrameJoin(frame_size=n, fs=fs).add_input('control', 2).add_input('probe', 1)
    y = 50.0 * np.sin(2 * np.pi * 500 * np.arange(frames * n) / fs)[:, None]
    events = [(k * period, 0, 'reference', k) for k in range(frames)]
    events += [(k * period + 1e-3, 1, 'probe', k) for k in range(frames)]
    events += [(k * period + 1e-3, 2, 'control', k) for k in range(frames) if not lost(k)]
    events += [((k + 1) * period + 1.5e-3, 3, 'bridge', k) for k in range(frames - 1)]
    events += [(i * WATCHDOG_PERIOD_S, 4, 'check', i)
               for i in range(round(frames * period / WATCHDOG_PERIOD_S))]
    drive: dict[int, np.ndarray] = {}  # frame -> the driver's drive frame
    out: dict[int, np.ndarray] = {}  # frame -> what the bridge wrote to the actuators
    ref_times: dict[int, float] = {}
    used: set[int] = set()  # control frames that reached the drive
    last_driven, trip, held = -1, None, 0
    u_out = np.zeros((n, 1))

    def publish(k: int, u: np.ndarray) -> None:
        nonlocal last_driven
        drive[k], last_driven = u, k
        for key in [key for key in ref_times if key <= k]:
            del ref_times[key]

    def answer() -> None:  # faulted: a safe frame for the newest reference not yet driven
        pending = [key for key in ref_times if key > last_driven]
        if pending:
            k0 = max(pending)
            publish(k0, core.safe_frame(n, after_gap=k0 > last_driven + 1))
            join.skip_to((max(pending) + 1) * n)

    for t, _, kind, k in sorted(events):
        sl = slice(k * n, (k + 1) * n)
        if kind == 'reference':
            if k > last_driven and len(drive) >= arm:
                ref_times[k] = t
            if core.fault:
                answer()
        elif kind in ('probe', 'control'):
            data = np.zeros((n, 1)) if kind == 'probe' else np.hstack((y[sl], np.zeros((n, 1))))
            for k0, got in join.offer(kind, frame_to_cdr(data, k * n, fs)):
                if k0 // n > last_driven:
                    if core.output_allowed:
                        used.add(k0 // n)
                    publish(k0 // n, core.drive(np.array(got['control'].data[:, :1]),
                                                got['probe'].data))
        elif kind == 'check':
            if ref_times and not core.fault and t - ref_times[min(ref_times)] > timeout:
                core.set_fault('watchdog')
                trip = t - loss_from * period
            if core.fault:
                answer()
        else:  # the bridge writes drive[k], or holds, or zeros
            if k in drive:
                held, u_out = 0, drive[k]
            else:
                held += 1
                if held > held_max:
                    u_out = np.zeros((n, 1))
            out[k] = u_out

    def zero_from(frames_out: dict[int, np.ndarray]) -> int | None:
        keys = sorted(k for k in frames_out if k >= loss_from)
        nonzero = [k for k in keys if np.any(frames_out[k] != 0)]
        if not keys or (nonzero and nonzero[-1] == keys[-1]):
            return None
        return nonzero[-1] + 1 if nonzero else keys[0]

    z = zero_from(out)
    after = [k for k in sorted(out) if k >= loss_from]
    first_zero = next((k for k in after if np.all(out[k] == 0)), None)
    again = [k for k in after if first_zero is not None and k > first_zero
             and np.any(out[k] != 0)]
    window = range(loss_from, frames if z is None else z)
    return {'driver_zero_from': zero_from(drive), 'bridge_zero_from': z, 'trip_s': trip,
            'control_lost': sum(1 for k in window if lost(k)),
            'control_discarded': sum(1 for k in window if not lost(k) and k not in used),
            'join_refused': dict(join.refused), 'state': core.state,
            'nonzero_after_zero': again,
            'pulse_peak_n': max((float(np.max(np.abs(out[k]))) for k in again), default=0.0),
            'timeout_s': timeout, 'held_max': held_max, 'ramp_s': core.config.ramp_time_s}


def _watchdog_fault(name: str, lost: Callable[[int], bool], loss_from: int = 150) -> FaultRow:
    r = watchdog_run(lost, loss_from)
    period = FAULT_N / FAULT_FS
    z = r['bridge_zero_from']
    trip = 'never' if r['trip_s'] is None else f"after {r['trip_s'] * 1e3:.0f} ms"
    again = r['nonzero_after_zero']
    pulse = (f"; the bridge wrote zeros after holding {r['held_max']} frames, then the ramp "
             f"for {len(again)} frames (a DC ramp from the last drive sample, "
             f"{r['pulse_peak_n']:.0f} N; the drive was a 50 N sine)" if again else '')
    dropped = (f"; the {r['control_discarded']} control frames that came after it were "
               'discarded' if r['control_discarded'] else '')
    held = (f"the bridge holds the last drive frame for {r['held_max']} frames, then writes "
            'zeros; ' if z is not None and r['trip_s'] is not None
            and z - loss_from <= r['held_max'] + 1 else '')
    return _fault_row(name, f"{held}the watchdog trips {trip} (timeout "
                      f"{r['timeout_s'] * 1e3:.0f} ms) and the driver answers with zeros (no "
                      f"ramp from the last value after undriven frames), then '{r['state']}' "
                      f"until ~/reset{pulse}{dropped}",
                      None if z is None else (z - loss_from) * period,
                      r['control_lost'] + r['control_discarded'], **r)


def fault_controller_dead() -> FaultRow:
    """The control frames stop for good (controller dead or frozen)."""
    return _watchdog_fault('controller dead: no control frames (driver watchdog, bridge hold)',
                           lambda k: k >= 150)


def fault_control_outage() -> FaultRow:
    """Five control frames (50 ms) lost, then control frames again."""
    return _watchdog_fault('5 control frames lost (50 ms), then control again (driver '
                           'watchdog, bridge hold)', lambda k: 150 <= k < 155)


#: In-process fault scenarios (cheap: the cores and joins, a simulated clock).
FAULTS: list[FaultScenario] = [fault_malformed_frames, fault_nonfinite_control, fault_estop,
                               fault_controller_dead, fault_control_outage]


# -- multi-process faults (avc_bringup.faults: the same runs as test/test_fault_*.py) ----------
def _graph_row(fault: str, r: dict[str, Any], kind: str) -> FaultRow:
    """A fault row from the figures of avc_bringup.faults.analyse; ``kind`` is what was lost:
    'control' (the watchdog trips), 'drive' (the bridge's hold, then zeros), 'probe' (control
    goes on) or 'device' (the bridge itself)."""
    from avc_bringup.faults import RECOVER_FRAMES
    t, rec = r['time_to_safe_s'], r['recovered_s']
    safe = {
        'control': f'output zero for good {_ms(t)} after the fault (the bridge holds 50 ms, '
                   "then zeros; the driver's watchdog trips at 200 ms and answers with zeros), "
                   f'the watchdog fault cleared by itself after {RECOVER_FRAMES} frames of '
                   'control on time',
        'drive': (f'no drive frames: the bridge held the last one 5 frames, then zeros '
                  f'({_ms(t)})' if t is not None else
                  f"the bridge's device loop stalled {r['output_gap_max_s']:.1f} s in a publish "
                  '(Fast DDS shared memory towards the killed reader, presumably): no output '
                  'frame at all meanwhile') + '; the restarted driver joined the current frames '
                 'at once',
        'probe': 'control never lost: the driver drove the control frames without a probe (W and '
                 'S-hat frozen meanwhile); the restarted identifier started from S-hat = 0',
        'device': 'the device loop stopped with the bridge; restarted, first_sample from 0 and '
                  'the handshake again, the consumers re-aligned on it (W kept)'}[kind]
    back = ('never back to >= 20 dB' if rec is None else
            f'>= 20 dB again {rec:.1f} s after the restart / restore')
    final = r['final_attenuation_db']
    outcome = (f"{safe}; {r['nonfinite_frames']} non-finite output frames; {back}"
               + ('' if final is None else f' ({final:.0f} dB at the end)')
               + f"; the observer lost {r['tap_gaps']} plant/error frames")
    return _fault_row(fault, outcome, t, r['uncontrolled_frames'], **r)


def _ms(t: float | None) -> str:
    return '–' if t is None else f'{t * 1e3:.0f} ms'


def _run_dir(name: str) -> pathlib.Path:
    return ROOT / 'bench' / 'out' / 'faults' / f'{name}-{time.strftime("%Y%m%d-%H%M%S")}'


def _with_domain(run: Callable[[int], dict[str, Any]]) -> dict[str, Any]:
    """Run with a ROS domain id of its own (lock file, as the tests), on localhost."""
    from avc_bringup.isolation import claim_domain_id
    domain, fd = claim_domain_id()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('NUMBA_CACHE_DIR', str(ROOT / '.numba_cache'))
    try:
        return run(domain)
    finally:
        os.close(fd)


def fault_kill_restart(node: str) -> FaultScenario:
    """A node of the free-running loopback rig SIGKILLed once controlled, restarted 1 s later."""
    def scenario() -> FaultRow:
        from avc_bringup.faults import kill_restart
        r = _with_domain(lambda d: kill_restart(node, _run_dir(f'kill-{node}'), d))
        what = {'plant': 'the hardware bridge (loopback)'}.get(node, f'the {node}')
        kind = {'controller': 'control', 'driver': 'drive', 'identifier': 'probe',
                'plant': 'device'}[node]
        return _graph_row(f'{what} killed (SIGKILL) mid-run, restarted 1 s later (loopback '
                          'rig, free-running)', r, kind)
    scenario.__name__ = f'fault_kill_{node}'
    return scenario


def fault_link_cut() -> FaultRow:
    """The rig host and the controller host (two network namespaces, a veth pair, UDP only):
    the link down for 1.5 s, then up."""
    from avc_bringup.faults import link_cut, netns_available
    why = netns_available()
    name = ('network link cut for 1.5 s between the rig host (bridge + driver) and the '
            'controller host (controller + identifier), two network namespaces')
    if why:
        return _fault_row(name, f'not run: {why}', None, None)
    r = _with_domain(lambda d: link_cut(_run_dir('link-cut'), d, suffix=str(os.getpid() % 1000)))
    return _graph_row(name, r, 'control')


#: Multi-process fault scenarios (``--multi-process``, about 2 min): each node of the
#: free-running rig killed and restarted, and the link between two hosts cut and restored.
MULTI_PROCESS_FAULTS: list[FaultScenario] = [
    *(fault_kill_restart(node) for node in ('controller', 'identifier', 'driver', 'plant')),
    fault_link_cut]


def fault_section(args: argparse.Namespace) -> dict[str, Any]:
    """Run and print the fault table."""
    scenarios = FAULTS + (MULTI_PROCESS_FAULTS if args.multi_process else [])
    rows = [f() for f in scenarios]
    print('\nfaults (in process: the nodes\' cores and joins, simulated clock; N = 100 at 10 kHz '
          'for the drive and watchdog rows' + ('; then the multi-process rows: the rig '
                                               'free-running through the real graph'
                                               if args.multi_process else '') + ')\n')
    print('| fault | what happened | time to safe drive | messages lost |')
    print('|---|---|---|---|')
    for r in rows:
        t = r['time_to_safe_drive_s']
        print(f"| {r['fault']} | {r['outcome']} | {'–' if t is None else f'{t * 1e3:.0f} ms'} | "
              f"{'–' if r['messages_lost'] is None else r['messages_lost']} |")
    if not args.multi_process:
        print('\nmulti-process faults (node kill / restart, network link cut): --multi-process '
              '(about 2 min; the same runs as test/test_fault_restart.py, test_fault_netns.py)')
    return {'rows': rows, 'multi_process': bool(args.multi_process and MULTI_PROCESS_FAULTS)}


# -- main --------------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--only', action='append', choices=SECTIONS, help='run only this section')
    for name in SECTIONS:
        p.add_argument(f'--skip-{name}', action='store_true', help=f'skip the {name} section')
    p.add_argument('--scenario', action='append', choices=sorted(SCENARIOS),
                   help='FIR scenarios (default: the four path changes)')
    p.add_argument('--method', action='append', help='FIR methods (default: modified, '
                   'modified-plain)')
    p.add_argument('--variance', action='append', type=float, help='probe variances sigma^2')
    p.add_argument('--seeds', type=int, default=10, help='FIR seeds 0 .. SEEDS-1')
    p.add_argument('--frame', type=int, default=1, help='FIR frame size N (1: per sample)')
    p.add_argument('--before-s', type=float, default=0.2, help='window before the change [s]')
    p.add_argument('--level-db', type=float, default=20.0,
                   help='re-convergence level: attenuation [dB], positive = reduced')
    p.add_argument('--gearbox-seeds', type=int, default=10)
    p.add_argument('--gearbox-change', action='append', help='gearbox changes (default: all)')
    p.add_argument('--multi-process', action='store_true', help='also the multi-process faults')
    p.add_argument('--jobs', type=int, default=2, choices=(1, 2))
    p.add_argument('--out', type=pathlib.Path, default=ROOT / 'bench' / 'out' /
                   'robustness.json')
    args = p.parse_args(argv)
    args.method = args.method or ['modified', 'modified-plain']
    sections = [s for s in (args.only or SECTIONS) if not getattr(args, f'skip_{s}')]
    runners = {'fir': fir_section, 'gearbox': gearbox_section, 'faults': fault_section}
    t0 = time.perf_counter()
    result: dict[str, Any] = {name: runners[name](args) for name in sections}
    result.update(wall_s=time.perf_counter() - t0, load_average=os.getloadavg())
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1, default=float))
    print(f"\nwall {result['wall_s']:.0f} s; wrote {args.out}")
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
