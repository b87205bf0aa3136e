"""The gearbox run's figures, per speed segment: overall attenuation against the physical limit,
every controlled order, the probe, the drive (numpy only, no rclpy).

Sign convention, the one of every table and JSON file of the project: attenuation in dB is
10 log10(P_d / P_e) (or 20 log10(A_d / A_e) for a line), positive = the vibration is reduced.

* overall: mean square of the error acceleration e against the uncontrolled twin d (same seed
  and noise samples, u = 0) over the last ``WINDOW_S`` of the segment, per sensor s3/s4;
* limit: :func:`avc_bringup.limit.harmonic_limit` at the segment's speed and the run's cut-off
  (every order below it cancelled by least-squares forces, on the simulated plant);
* orders: :func:`avc_bringup.spectra.harmonic_table` for every order below the cut-off (line
  amplitudes of d and e, attenuation counted down to the noise floor of e);
* converged after: from the segment's start to the end of the first 0.1 s window from which
  every later window of the segment has the overall attenuation >= REQUIRED_OVERALL_DB at both
  sensors;
* probe gain drop: 20 log10 of the rms of the injected probe v' in the first frame of control
  over its rms in the window (the fall of the Eq. 19 gain, read from the signal both the
  pipeline and the graph record);
* drive: the largest |u| in the window, and whether any sample of it is at the force limit.

A speed ramp (consecutive ramps together) is one segment with its own figures: the overall
attenuation in consecutive WINDOW_S windows over the whole ramp and their mean (the mean of the
window dB values, the issue's figure for a run-up, >= REQUIRED_RAMP_DB), the drive over it. It
has no order table, limit or converged-after: a line sweeps through a fixed-frequency window
and a constant-speed limit does not apply (``bench/gearbox_orders.py`` tracks the orders of a
ramp with the mesh phase).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from avc_bringup import spectra
from avc_bringup.presets import GEARBOX_CUTOFF_HZ, rpm_track
from gear_plant_sim.gearbox.plant import order_taper

#: The issue's acceptance: overall >= 15 dB in each segment's last 0.5 s; every order whose line
#: stands >= 10 dB above the noise floor reduced by >= 20 dB; converged within 2 s.
REQUIRED_OVERALL_DB = 15.0
REQUIRED_ORDER_DB = 20.0
ORDER_ABOVE_FLOOR_DB = 10.0
CONVERGE_WITHIN_S = 2.0
#: Issue 4's per-harmonic acceptance at f_m, 2 f_m, 3 f_m.
REQUIRED_FIRST3_DB = (20.0, 30.0, 20.0)
#: Issue 14's run-up acceptance: the overall attenuation averaged over the ramp's windows.
REQUIRED_RAMP_DB = 10.0
WINDOW_S = 0.5
TEETH = 28
U_MAX = 200.0


def _db(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    with np.errstate(divide='ignore', invalid='ignore'):
        return 10.0 * np.log10(num / den)


def segments(cfg: Any, n: int) -> list[tuple[float, int, int]]:
    """(rpm, start, end) sample ranges of constant speed; a ramp is one segment of its own,
    labelled with its end speed (its window is the last WINDOW_S of the ramp)."""
    rpm = rpm_track(cfg, n)
    change = np.nonzero(np.diff(rpm) != 0)[0] + 1
    starts = [0, *change.tolist()]
    ends = [*starts[1:], n]
    out: list[tuple[float, int, int]] = []
    ramp = False
    for a, b in zip(starts, ends, strict=True):
        one = b - a == 1  # a sample of a ramp
        if one and ramp and out:
            out[-1] = (float(rpm[b - 1]), out[-1][1], b)
        else:
            out.append((float(rpm[b - 1]), a, b))
        ramp = one
    return out


def gearbox_report(cfg: Any, result: Any, *, limit: bool = True) -> dict[str, Any]:
    """The figures of a gearbox run (module docstring), JSON-ready."""
    e, d, u, fs = result.e, result.d, result.u, cfg.fs
    n = len(e)
    cutoff = float(cfg.plant_options.get('order_cutoff_hz') or GEARBOX_CUTOFF_HZ)
    fade = float(cfg.plant_options.get('order_fade_hz') or 0.0)
    orders_all = tuple(int(h) for h in cfg.plant_options.get('harmonics', ()))
    v = np.asarray(result.v, dtype=float)
    v0 = float(np.sqrt(np.mean(v[:cfg.frame] ** 2))) if len(v) else float('nan')
    segs = []
    track = rpm_track(cfg, n)
    for rpm, a, b in segments(cfg, n):
        f_m = TEETH * rpm / 60.0
        w = round(WINDOW_S * fs)
        seg: dict[str, Any] = {'rpm': rpm, 'f_m_hz': f_m, 'start_s': a / fs, 'end_s': b / fs}
        if b - a < w or result.diverged:
            seg['short'] = b - a < w
            segs.append(seg)
            continue
        if np.ptp(track[a:b]) > 0.0:
            segs.append(_ramp_segment(seg, track[a:b], d[a:b], e[a:b], u[a:b], w))
            continue
        sl = slice(b - w, b)
        overall = _db(np.mean(d[sl] ** 2, axis=0), np.mean(e[sl] ** 2, axis=0))
        seg['overall_attenuation_db'] = [float(v) for v in overall]
        orders = [h for h in orders_all if h * f_m < cutoff]
        rows = spectra.harmonic_table(e[:b], d[:b], fs, f_m, orders, WINDOW_S) if orders else []
        weight = order_taper(np.asarray(orders, dtype=float) * f_m, cutoff, fade)
        seg['orders'] = [{'order': h, 'f_hz': h * f_m, 'weight': float(c),
                          'd_amplitude': [r.d_amplitude for r in row],
                          'e_amplitude': [r.e_amplitude for r in row],
                          'e_floor': [r.e_floor for r in row],
                          'attenuation_db': [r.attenuation_db for r in row]}
                         for h, c, row in zip(orders, weight, rows, strict=True)]
        # converged: 0.1 s windows of the segment, overall >= required at both sensors from then
        win = round(0.1 * fs)
        ends = np.arange(a + win, b + 1, win)
        ok = np.array([np.all(_db(np.mean(d[k - win:k] ** 2, axis=0),
                                  np.mean(e[k - win:k] ** 2, axis=0)) >= REQUIRED_OVERALL_DB)
                       for k in ends])
        conv = None
        if len(ok) and ok[-1]:
            bad = np.nonzero(~ok)[0]
            conv = float((ends[bad[-1] + 1] if len(bad) else ends[0]) - a) / fs
        seg['converged_after_s'] = conv
        v_rms = float(np.sqrt(np.mean(v[sl] ** 2)))
        seg['probe_rms_n'] = v_rms
        seg['probe_gain_db_drop'] = (float(20.0 * np.log10(v0 / v_rms)) if v_rms > 0 and v0 > 0
                                     else None)
        seg['max_drive_n'] = float(np.max(np.abs(u[sl])))
        seg['drive_at_limit'] = bool(np.any(np.abs(u[sl]) >= U_MAX))
        if limit:
            from avc_bringup.limit import harmonic_limit
            params = cfg.plant_options.get('params') or {}
            kw = {'fs': fs, 'cutoff_hz': cutoff, 'seed': 0, 'load_torque': params.get('T_l'),
                  'noise_std': float(cfg.plant_options.get('noise_std', 0.002))}
            lim = harmonic_limit(rpm, **kw)
            seg['limit_bounded_n'] = None
            if lim.saturated:  # the least-squares forces exceed the drive: bounded at it
                lim = harmonic_limit(rpm, force_limit_n=U_MAX, **kw)
                seg['limit_bounded_n'] = U_MAX
            conv_lim = lim.converged_limit_db or lim.limit_db
            seg['limit_db'] = [float(v) for v in conv_lim]
        segs.append(seg)
    return {'overall_sign': 'positive dB = reduced', 'cutoff_hz': cutoff,
            'diverged': bool(result.diverged), 'segments': segs,
            'max_drive_n': float(np.max(np.abs(u))) if len(u) else 0.0}


def _ramp_segment(seg: dict[str, Any], rpm: np.ndarray, d: np.ndarray, e: np.ndarray,
                  u: np.ndarray, w: int) -> dict[str, Any]:
    """The figures of a ramp (module docstring)."""
    m = (len(e) // w) * w
    pd = np.mean(d[:m].reshape(-1, w, d.shape[1]) ** 2, axis=1)
    pe = np.mean(e[:m].reshape(-1, w, e.shape[1]) ** 2, axis=1)
    windows = _db(pd, pe)  # (windows, K)
    seg.update(ramp=True, rpm_min=float(rpm.min()), rpm_max=float(rpm.max()),
               rpm_start=float(rpm[0]), orders=[], limit_db=None, converged_after_s=None,
               probe_gain_db_drop=None,
               window_attenuation_db=[[float(v) for v in row] for row in windows],
               ramp_mean_attenuation_db=[float(v) for v in windows.mean(axis=0)],
               overall_attenuation_db=[float(v) for v in _db(np.mean(d[-w:] ** 2, axis=0),
                                                             np.mean(e[-w:] ** 2, axis=0))],
               max_drive_n=float(np.max(np.abs(u))),
               drive_at_limit=bool(np.any(np.abs(u) >= U_MAX)))
    return seg


def _label(seg: dict[str, Any]) -> str:
    if seg.get('ramp'):
        return f"ramp {seg['rpm_min']:.0f}-{seg['rpm_max']:.0f} rpm"
    return f"{seg['rpm']:g} rpm"


def final_overall_db(report: dict[str, Any]) -> list[float] | None:
    """The overall attenuation per error sensor of the report's last segment [dB, positive =
    reduced] (None: diverged or not computed): what a run's exit status judges."""
    segs = [seg for seg in report.get('segments', ()) if 'overall_attenuation_db' in seg]
    return segs[-1]['overall_attenuation_db'] if segs else None


def acceptance(report: dict[str, Any]) -> tuple[bool, list[str]]:
    """Whether the run meets the issue's acceptance, and one line per failed item."""
    fails: list[str] = []
    if report['diverged']:
        return False, ['diverged']
    for seg in report['segments']:
        label = _label(seg)
        if 'overall_attenuation_db' not in seg:
            fails.append(f'{label}: shorter than the {WINDOW_S} s window')
            continue
        if seg.get('ramp'):
            worst = min(seg['ramp_mean_attenuation_db'])
            if worst < REQUIRED_RAMP_DB:
                fails.append(f'{label}: overall {worst:.1f} dB averaged over the ramp < '
                             f'{REQUIRED_RAMP_DB:g} dB')
            continue  # the drive may touch its limit while an order crosses a resonance
        worst = min(seg['overall_attenuation_db'])
        if worst < REQUIRED_OVERALL_DB:
            fails.append(f'{label}: overall {worst:.1f} dB < {REQUIRED_OVERALL_DB:g} dB')
        for o in seg['orders']:
            if o['weight'] < 1.0:
                continue  # fading out towards the cut-off: partly controlled by design
            for k, att in enumerate(o['attenuation_db']):
                above = 20.0 * np.log10(o['d_amplitude'][k] / o['e_floor'][k])
                if above >= ORDER_ABOVE_FLOOR_DB and att < REQUIRED_ORDER_DB:
                    fails.append(f"{label}: order {o['order']} at s{3 + k} {att:.1f} dB < "
                                 f'{REQUIRED_ORDER_DB:g} dB')
        if seg['drive_at_limit']:
            fails.append(f'{label}: drive at the {U_MAX:g} N limit in steady state')
        conv = seg['converged_after_s']
        if conv is None or conv > CONVERGE_WITHIN_S:
            fails.append(f'{label}: not converged within {CONVERGE_WITHIN_S:g} s')
    return not fails, fails


def format_report(report: dict[str, Any]) -> list[str]:
    """The overall table first, then the order table of each segment."""
    lines = [f"overall attenuation at the error sensors, last {WINDOW_S} s of each segment "
             f"(positive dB = reduced; limit: every order below {report['cutoff_hz']:g} Hz "
             'cancelled, on the simulated plant)',
             f"  {'segment':<24} {'s3 [dB]':>8} {'s4 [dB]':>8} {'limit s3/s4':>12} "
             f"{'converged':>10} {'probe gain':>11} {'max |u|':>8}"]
    ramps, bounded = [], []
    for seg in report['segments']:
        label = f"{seg['rpm']:g} rpm (f_m {seg['f_m_hz']:.1f} Hz)"
        if 'overall_attenuation_db' not in seg:
            lines.append(f'  {label:<24} (no steady window)')
            continue
        if seg.get('ramp'):
            ramps.append(seg)
            att = seg['ramp_mean_attenuation_db']
            lines.append(f"  {_label(seg) + ' *':<24} {att[0]:8.1f} {att[1]:8.1f} {'-':>12} "
                         f"{'-':>10} {'-':>11} {seg['max_drive_n']:6.1f} N")
            continue
        att = seg['overall_attenuation_db']
        lim = seg.get('limit_db')
        lim_s = f'{lim[0]:.1f}/{lim[1]:.1f}' if lim else 'n/a'
        if lim and seg.get('limit_bounded_n'):
            lim_s += ' b'
            bounded.append(seg)
        conv = seg['converged_after_s']
        drop = seg['probe_gain_db_drop']
        lines.append(f'  {label:<24} {att[0]:8.1f} {att[1]:8.1f} {lim_s:>12} '
                     f"{'never' if conv is None else f'{conv:.2f} s':>10} "
                     f"{'n/a' if drop is None else f'{-drop:+.0f} dB':>11} "
                     f"{seg['max_drive_n']:6.1f} N")
    for seg in bounded:
        lines.append(f"  b: at {seg['rpm']:g} rpm the least-squares forces exceed the drive; "
                     f"the limit is that of forces bounded at {seg['limit_bounded_n']:g} N "
                     '(avc_bringup.bounded_forces)')
    for seg in ramps:
        win = np.asarray(seg['window_attenuation_db'])
        lines.append(f"  * {_label(seg)} from {seg['start_s']:.1f} to {seg['end_s']:.1f} s: "
                     f'the mean of its {len(win)} windows of {WINDOW_S} s (issue 14: >= '
                     f'{REQUIRED_RAMP_DB:g} dB), lowest window {win.min(axis=0)[0]:.1f} / '
                     f'{win.min(axis=0)[1]:.1f} dB; no order table, limit or converged-after on '
                     'a ramp (bench/gearbox_orders.py tracks its orders)')
    for seg in report['segments']:
        if not seg.get('orders'):
            continue
        lines.append(f"\norders at {seg['rpm']:g} rpm: line amplitudes of d and e [m/s^2], "
                     'attenuation [dB] (down to the noise floor of e)')
        lines.append(f"  {'order':>5} {'f [Hz]':>8} {'A_d s3':>9} {'A_e s3':>9} {'att s3':>7} "
                     f"{'A_d s4':>9} {'A_e s4':>9} {'att s4':>7} {'floor':>9} {'weight':>6}")
        for o in seg['orders']:
            lines.append(f"  {o['order']:5d} {o['f_hz']:8.1f} {o['d_amplitude'][0]:9.2e} "
                         f"{o['e_amplitude'][0]:9.2e} {o['attenuation_db'][0]:7.1f} "
                         f"{o['d_amplitude'][1]:9.2e} {o['e_amplitude'][1]:9.2e} "
                         f"{o['attenuation_db'][1]:7.1f} {o['e_floor'][0]:9.1e} "
                         f"{o['weight']:6.2f}")
        lines.append('  (weight: the reference amplitude of the order, < 1 in the fade band below '
                     'the cut-off, where the order is controlled in part by design)')
    return lines


__all__ = ['REQUIRED_OVERALL_DB', 'acceptance', 'format_report', 'gearbox_report', 'segments']
