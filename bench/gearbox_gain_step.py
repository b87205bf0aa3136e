"""Issue 7, acceptance item 2: a change of actuator gain mid-run on the gearbox, default config.

The issue-4 gearbox configuration (avc_bringup.presets.gearbox_three_orders_config: 500 rpm,
5 N m,
sensor noise 0.002 m/s^2, tacho reference at 1-3 f_m, 2 actuators x 2 error sensors s3/s4,
'modified' with online S_hat after 1 s of pre-identification, N = 150, L_s = 128) runs
``duration_s`` = 4.1 s of control; at ``change_at_s`` = 2 s of control (converged: the
start-up takes about 1.4 s) the force constant of both GMAs is multiplied by a factor
(``RunConfig.change``: 'gain0.3', 'gain3', 'sign-flip' = -1; GearboxPlant
``actuator_gain_steps``, applied on its exact sample). The controller's loop-gain tracking
(``gain_track``, on in this configuration) rescales W and its step when it finds the gain grown
or reversed, its fall estimate (``gain_fall``, on too) when it finds it fallen, sized by the
level meter (``gain_fall_level``); the ungated divergence watchdog (``watchdog_ungated``, on
too) resets W and halves its step when the error power runs away. The row 'none' is the same
run without a change (its windows as if the change came at ``change_at_s``). Per run:

* ``diverged``: the pipeline's divergence (|e| > 1000 max |d| or non-finite), the drive at the
  actuator force limit (200 N), or the error's rms over the last 0.5 s above 1.1 x the
  uncontrolled one (the closed-loop tests' broadband bound); ``diverged_before_change``: it
  had already (drive at the limit, a non-finite error or an amplified line before the change);
* ``attenuation_before_db`` / ``attenuation_after_db``: (H = 3, K = 2) attenuation at f_m, 2 f_m,
  3 f_m x (s3, s4) over the last 0.5 s before the change and the last 0.5 s of the run
  (avc_bringup.spectra: against the uncontrolled twin, down to the noise floor of e);
* ``reconverge_s``: time from the change to the end of the first trailing 0.5 s window (hop
  0.05 s, windows wholly after the change) from which every line at both sensors stays at or
  above 20 / 30 / 20 dB to the end of the run: the speed-step criterion of ``./avc demo``
  (avc_bringup.demo.gearbox_rows); None if never. ``reconverge_per_harmonic_s``: the same per
  line (both sensors), as bench/gearbox_control.py reports the speed step: the f_m line is only
  ~21-23 dB above the sensor noise (the attenuation is counted down to that floor), so against
  its 20 dB it wavers by +-2 dB, before the change too;
* ``reconverge_to_before_s``: the same with each line's threshold lowered to its own level
  before the change minus :data:`BACK_MARGIN_DB` where that was below the requirement (a line
  the run never held at 20 dB, because it is cancelled into the sensor noise, is back when it
  is back where it was); None if never;
* ``reconverge_vs_unchanged_s`` (changes only, with the row ``none`` run): the same with each
  line's threshold, per window, lowered to the same seed's run without the change (same noise
  and disturbance samples) minus :data:`BACK_MARGIN_DB` where that was below the requirement:
  the change no longer shows against the converged run it interrupted, even where the sensor
  noise keeps a line under its 20 dB in that run too; None if never;
* ``loop_gain_events``: (time [s of control], loop gain) of each rescale of W;
  ``watchdog_events``: (time [s of control], W step scale after it) of each watchdog reset.

    OPENBLAS_NUM_THREADS=1 ./avc python bench/gearbox_gain_step.py [--seeds 10]
        [--change none --change gain0.3 --change gain3 --change sign-flip] [--no-gain-track]
        [--no-gain-fall] [--no-fall-level] [--no-watchdog]

prints a table (median / worst over the seeds) and writes bench/out/gearbox_gain_step.json.
``gearbox_gain_step_runs(change, seeds)`` is the function other benches import.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time
from collections.abc import Sequence
from typing import Any

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import numpy as np

from avc_bringup import pipeline, spectra
from avc_bringup.presets import gearbox_three_orders_config

ROOT = pathlib.Path(__file__).resolve().parents[1]
OUT = ROOT / 'bench' / 'out'
#: Minimum attenuation [dB] at f_m, 2 f_m, 3 f_m (issue 4), the convergence criterion.
REQUIRED = (20.0, 30.0, 20.0)
HARMONICS = (1, 2, 3)
TEETH = 28
WINDOW_S = 0.5
#: Re-convergence to the level before the change: each line within this much of it [dB].
BACK_MARGIN_DB = 3.0
HOP_S = 0.05
#: Change time [s of control] and run length: 1 s of pre-identification + 4.1 s = 340 frames of
#: 150 samples (the graph runs whole frames), 2.1 s after the change.
CHANGE_AT_S = 2.0
DURATION_S = 4.1
CHANGES = ('gain0.3', 'gain3', 'sign-flip')
#: The baseline row: the same run without a change (evaluated as if one came at change_at_s).
NO_CHANGE = 'none'


def gearbox_gain_step_config(change: str, seed: int = 0, change_at_s: float = CHANGE_AT_S,
                             duration_s: float = DURATION_S, **overrides: Any
                             ) -> pipeline.RunConfig:
    """The run: the project's gearbox preset with the actuator gain change ``change`` at
    ``change_at_s`` [s of control] (:data:`NO_CHANGE`: none); ``overrides`` are further
    RunConfig fields."""
    if change == NO_CHANGE:
        return gearbox_three_orders_config(seed=seed, duration_s=duration_s, **overrides)
    return gearbox_three_orders_config(seed=seed, duration_s=duration_s, change_at_s=change_at_s,
                              change=change, **overrides)


def evaluate(res: pipeline.RunResult) -> dict[str, Any]:
    """Divergence, attenuation before / after and re-convergence time of one result."""
    cfg = res.config
    fs = cfg.fs
    rpm = float(cfg.plant_options.get('rpm', 500.0))
    f_m = TEETH * rpm / 60.0
    # no change (NO_CHANGE): the same windows as if one came at CHANGE_AT_S
    at_s = CHANGE_AT_S if cfg.change_at_s is None else cfg.change_at_s
    a = round(float(at_s) * fs)
    e, d = res.e, res.d
    tail = round(WINDOW_S * fs)
    finite = bool(np.all(np.isfinite(e)) and np.all(np.isfinite(res.u)))
    u_max = float(np.max(np.abs(res.u))) if finite and len(res.u) else float('nan')
    loud = finite and float(np.std(e[-tail:])) > 1.1 * float(np.std(d[-tail:]))
    # (the pipeline stops a diverged run early, leaving zeros after the stop)
    diverged = bool(res.diverged or not finite or not u_max < 200.0 - 1e-9 or loud)
    early = not (np.all(np.isfinite(e[:a])) and np.max(np.abs(res.u[:a])) < 200.0 - 1e-9)
    out: dict[str, Any] = {'seed': cfg.seed,
                           'change': NO_CHANGE if cfg.change_at_s is None else cfg.change,
                           'diverged': diverged,
                           'diverged_before_change': False,
                           'u_max': u_max, 'attenuation_before_db': None,
                           'attenuation_after_db': None, 'reconverge_s': None,
                           'reconverge_per_harmonic_s': [None] * len(HARMONICS),
                           'loop_gain_events': [[k / fs, round(g, 4)]
                                                for k, g in res.loop_gain_events],
                           'watchdog_events': [[k / fs, s] for k, s in res.watchdog_events]}
    req = np.asarray(REQUIRED)
    with np.errstate(all='ignore'):
        before = spectra.attenuation_db(e[:a], d[:a], fs, f_m, HARMONICS, WINDOW_S)
        if np.all(np.isfinite(before)):
            out['attenuation_before_db'] = before.round(2).tolist()
        out['diverged_before_change'] = bool(diverged and (early or not np.all(before > 0.0)))
        if diverged:
            return out
        after = spectra.attenuation_db(e, d, fs, f_m, HARMONICS, WINDOW_S)
        times, track = spectra.attenuation_vs_time(e[a:], d[a:], fs, f_m, HARMONICS,
                                                   window_s=WINDOW_S, hop_s=HOP_S)
    conv = spectra.convergence_time(times, track, req) if len(times) else None
    back = None
    if len(times) and 'attenuation_before_db' in out:
        floor = np.minimum(req[:, None], np.asarray(out['attenuation_before_db']) - BACK_MARGIN_DB)
        back = spectra.convergence_time(times, track, floor)
    # per harmonic (both sensors), as bench/gearbox_control.py: f_m is at the noise floor
    per_h = [spectra.convergence_time(times, track[:, h:h + 1], req[h:h + 1])
             if len(times) else None for h in range(len(HARMONICS))]
    # the worst line per window relative to its requirement (the trace of the re-convergence)
    margin = np.min(track - req[None, :, None], axis=(1, 2)) if len(times) else np.zeros(0)
    out.update(attenuation_after_db=after.round(2).tolist(),
               reconverge_s=None if conv is None else round(conv, 3),
               reconverge_to_before_s=None if back is None else round(back, 3),
               reconverge_per_harmonic_s=[None if t is None else round(t, 3) for t in per_h],
               worst_margin_db=[(round(float(t), 3), round(float(m), 2))
                                for t, m in zip(times, margin, strict=True)],
               track_db=track.round(3).tolist())
    return out


def reconverge_vs_unchanged(row: dict[str, Any], unchanged: dict[str, Any]) -> float | None:
    """``reconverge_vs_unchanged_s`` of a change's run against the same seed's run without it
    (module docstring); None if never or if either has no track (diverged)."""
    if row.get('track_db') is None or unchanged.get('track_db') is None:
        return None
    track, ref = np.asarray(row['track_db']), np.asarray(unchanged['track_db'])
    # the window ends after the change, as attenuation_vs_time gives them (same for both runs)
    times = WINDOW_S + HOP_S * np.arange(len(track))
    thresholds = np.minimum(np.asarray(REQUIRED)[None, :, None], ref - BACK_MARGIN_DB)
    t = spectra.convergence_time(times, track, thresholds)
    return None if t is None else round(t, 3)


def gearbox_gain_step_runs(change: str, seeds: Sequence[int], *,
                           change_at_s: float = CHANGE_AT_S, duration_s: float = DURATION_S,
                           **overrides: Any) -> list[dict[str, Any]]:
    """Run the default gearbox configuration with the actuator gain change ``change`` for each
    seed; one dict per run (module docstring): seed, change, diverged, u_max,
    attenuation_before_db and attenuation_after_db ((3, 2) lists [dB], f_m / 2 f_m / 3 f_m x
    s3 / s4; None if the run did not finish finite), reconverge_s (None: not re-converged),
    worst_margin_db (per window after the change: (time [s after the change], worst line minus
    its requirement [dB])), wall_s.

    :param change: 'gain0.3', 'gain3' or 'sign-flip' (pipeline.GEARBOX_GAIN_CHANGES).
    :param seeds: RunConfig seeds (plant noise and probe streams).
    :param overrides: further RunConfig fields (e.g. frame, method).
    """
    rows = []
    for seed in seeds:
        cfg = gearbox_gain_step_config(change, int(seed), change_at_s, duration_s, **overrides)
        t0 = time.perf_counter()
        res = pipeline.run(cfg, progress=False)
        row = evaluate(res)
        row['wall_s'] = round(time.perf_counter() - t0, 2)
        rows.append(row)
    return rows


def _cell(median: list[float], worst: list[float]) -> str:
    """'f_m / 2 f_m / 3 f_m (worst ...)' [dB], or a dash without runs."""
    if not median:
        return '–'
    return (f"{' / '.join(f'{v:.1f}' for v in median)} "
            f"({' / '.join(f'{v:.1f}' for v in worst)})")


def summary_rows(change: str, rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Median and worst (minimum over seeds and sensors) per harmonic, before the change over the
    runs that had not diverged by then, after it over those that did not diverge; divergence and
    re-convergence counts."""

    def stat(key: str) -> tuple[list[float], list[float]]:
        ok = [r for r in rows if r[key] is not None and not (
            r['diverged'] if key == 'attenuation_after_db' else r['diverged_before_change'])]
        if not ok:
            return [], []
        arr = np.array([r[key] for r in ok])  # (runs, H, K)
        return (np.median(arr.min(axis=2), axis=0).round(1).tolist(),
                arr.min(axis=(0, 2)).round(1).tolist())

    rec = [r['reconverge_s'] for r in rows if r['reconverge_s'] is not None and not r['diverged']]
    within = sum(1 for t in rec if t <= 2.0)
    back = sum(1 for r in rows if not r['diverged'] and r.get('reconverge_to_before_s') is not None
               and r['reconverge_to_before_s'] <= 2.0)
    vs_unchanged = (sum(1 for r in rows if not r['diverged']
                        and r['reconverge_vs_unchanged_s'] is not None
                        and r['reconverge_vs_unchanged_s'] <= 2.0)
                    if rows and 'reconverge_vs_unchanged_s' in rows[0] else None)
    per_h = [sum(1 for r in rows if not r['diverged'] and r['reconverge_per_harmonic_s'][h]
                 is not None and r['reconverge_per_harmonic_s'][h] <= 2.0)
             for h in range(len(HARMONICS))]
    b_med, b_min = stat('attenuation_before_db')
    a_med, a_min = stat('attenuation_after_db')
    return {'change': change, 'runs': len(rows),
            'diverged': sum(r['diverged'] for r in rows),
            'diverged_before_change': sum(r.get('diverged_before_change', False) for r in rows),
            'reconverged_within_2s': within,
            'reconverged_within_2s_per_harmonic': per_h,
            'back_to_before_within_2s': back,
            'back_to_unchanged_within_2s': vs_unchanged,
            'loop_gain_rescales': sum(len(r.get('loop_gain_events', ())) for r in rows),
            'watchdog_resets': sum(len(r.get('watchdog_events', ())) for r in rows),
            'watchdog_runs': sum(1 for r in rows if r.get('watchdog_events')),
            'reconverge_s_median': float(np.median(rec)) if rec else None,
            'reconverge_s_worst': max(rec) if len(rec) == len(rows) else None,
            'before_median_db': b_med, 'before_worst_db': b_min,
            'after_median_db': a_med, 'after_worst_db': a_min}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--seeds', type=int, default=10, help='seeds 0 .. SEEDS-1')
    p.add_argument('--change', action='append', choices=(NO_CHANGE, *CHANGES),
                   help=f'changes to run (default: all, and {NO_CHANGE!r}, the same runs '
                   'without a change)')
    p.add_argument('--no-gain-track', action='store_true',
                   help='without the loop-gain tracking (the configuration before it)')
    p.add_argument('--no-gain-fall', action='store_true',
                   help='without the fall estimate of the loop gain (the tracker acts on rises '
                   'and reversals only, the configuration before it)')
    p.add_argument('--no-fall-level', action='store_true',
                   help='a fall sized by the fall estimate\'s own reading, not by the level '
                   'meter (the configuration before it)')
    p.add_argument('--no-watchdog', action='store_true',
                   help='without the ungated divergence watchdog (the configuration before it)')
    p.add_argument('--out', default=None,
                   help='JSON output (default bench/out/gearbox_gain_step[_no_...].json)')
    args = p.parse_args(argv)
    ctl: dict[str, Any] = {}
    if args.no_gain_track:
        ctl['gain_track'] = False
    if args.no_gain_fall:
        ctl['gain_fall'] = False
    if args.no_fall_level:
        ctl['gain_fall_level'] = False
    if args.no_watchdog:
        ctl['watchdog_ungated'] = False
    overrides: dict[str, Any] = {'controller_options': ctl} if ctl else {}
    if args.out is None:
        suffix = ''.join(s for s, on in (('_no_gain_track', args.no_gain_track),
                                         ('_no_gain_fall', args.no_gain_fall),
                                         ('_no_fall_level', args.no_fall_level),
                                         ('_no_watchdog', args.no_watchdog)) if on)
        args.out = str(OUT / f'gearbox_gain_step{suffix}.json')
    changes = args.change or [NO_CHANGE, *CHANGES]
    seeds = list(range(args.seeds))
    t0 = time.perf_counter()
    result: dict[str, Any] = {'config': gearbox_gain_step_config(changes[0],
                                                                 **overrides).to_dict(),
                              'change_at_s': CHANGE_AT_S, 'duration_s': DURATION_S,
                              'required_db': REQUIRED, 'changes': {}}
    print(f'gearbox, default configuration (modified)'
          f'{", without the loop-gain tracking" if args.no_gain_track else ""}'
          f'{", without the fall estimate" if args.no_gain_fall else ""}'
          f'{", falls sized by the estimate" if args.no_fall_level else ""}'
          f'{", without the divergence watchdog" if args.no_watchdog else ""}, actuator gain '
          f'change at {CHANGE_AT_S} s of {DURATION_S} s of control, seeds 0..{args.seeds - 1}; '
          'attenuation [dB] f_m / 2 f_m / 3 f_m, smaller of s3/s4: median (worst) over the runs '
          'that did not diverge\n')
    print('| change | diverged (before the change) | re-converged <= 2 s: all lines | f_m / '
          '2 f_m / 3 f_m | back to the level before <= 2 s | back to the unchanged run <= 2 s | '
          're-converge median / worst | last 0.5 s before | last 0.5 s of the run | W rescales | '
          'watchdog resets (runs) |')
    print('|---|---|---|---|---|---|---|---|---|---|---|')
    unchanged: dict[int, dict[str, Any]] = {}
    for change in changes:
        rows = gearbox_gain_step_runs(change, seeds, **overrides)
        if change == NO_CHANGE:
            unchanged = {r['seed']: r for r in rows}
        elif unchanged:
            for r in rows:
                r['reconverge_vs_unchanged_s'] = reconverge_vs_unchanged(r, unchanged[r['seed']])
        s = summary_rows(change, rows)
        result['changes'][change] = {'summary': s, 'runs': rows}
        med = '-' if s['reconverge_s_median'] is None else f'{s["reconverge_s_median"]:.2f}'
        worst = '-' if s['reconverge_s_worst'] is None else f'{s["reconverge_s_worst"]:.2f}'
        n, vs = s['runs'], s['back_to_unchanged_within_2s']
        print(f'| {change} | {s["diverged"]}/{n} ({s["diverged_before_change"]}) | '
              f'{s["reconverged_within_2s"]}/{n} | '
              f'{" / ".join(str(c) for c in s["reconverged_within_2s_per_harmonic"])} | '
              f'{s["back_to_before_within_2s"]}/{n} | '
              f'{"-" if vs is None else f"{vs}/{n}"} | '
              f'{med} / {worst} s | '
              f'{_cell(s["before_median_db"], s["before_worst_db"])} | '
              f'{_cell(s["after_median_db"], s["after_worst_db"])} | '
              f'{s["loop_gain_rescales"]} | {s["watchdog_resets"]} ({s["watchdog_runs"]}) |',
              flush=True)
    result['wall_s'] = round(time.perf_counter() - t0, 1)
    result['load_average'] = os.getloadavg()
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    print(f'wrote {out} ({result["wall_s"]} s)', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
