"""Every mesh order below the cut-off: attenuation at constant speeds and through a run-up.

The project's gearbox configuration (avc_bringup.presets.gearbox_run_config: every mesh order
h with h f_m below the 4.5 kHz cut-off in the reference, fully weighted up to 3.8 kHz, the
Newton step of W, online S_hat with the Eq. 19 probe), in process (avc_bringup.pipeline.run),
error e at s3/s4 against the uncontrolled twin d (same seed and noise samples, u = 0).
Attenuation is 10 log10(P_d / P_e) (20 log10(A_d / A_e) for a line): positive = reduced.

1. Constant speeds (default 500, 750, 1000, 1250, 1500 rpm) x seeds 0 .. N-1, 2 s of control
   after the 1 s pre-identification: avc_bringup.gearbox_report over the last 0.5 s (overall
   attenuation per sensor, median and worst over the seeds; the physical limit
   avc_bringup.limit.harmonic_limit at that speed; result minus limit; converged-after; max
   |u|; the fall of the probe gain; the worst fully controlled order, weight 1, among those
   whose uncontrolled line stands >= 10 dB above the noise floor of e).
2. The run-up (500 -> 1500 rpm in 10 s, then back to 500 rpm in 10 s, seed 0): overall
   attenuation in consecutive 0.5 s windows vs time and rpm, its mean over the run (the mean of
   the window dB values and the dB of the mean power ratio P_e / P_d), the windows below 10 dB
   and 15 dB, and per order h = 1 .. 19 the attenuation in every window where h f_m stays
   below 3.8 kHz (weight 1): a least-squares fit of cos/sin of h times the plant's exact mesh
   phase, read from the order-1 pair of the recorded tacho reference RunResult.x, jointly for
   every order below Nyquist (rectangular window; a line stays coherent while f_m sweeps up to
   25 Hz within a window, where a fixed-frequency DFT would smear it); counted down to the
   fit's noise floor of e (2 rms(residual) / sqrt(n), the rms amplitude of a fit to noise).
3. Figures in docs/img/: gearbox-orders-spectra.png (spectra of d and e, 500 and 1000 rpm,
   s3/s4, the Hann window of the order table), gearbox-orders-bars.png (line amplitudes per
   order), gearbox-orders-rampup.png (rpm, overall and per-order attenuation through the
   run-up).

Runs go to a process pool of at most 2 workers (OPENBLAS_NUM_THREADS=1). Prints the tables and
writes bench/out/gearbox_orders.json (with the machine's load average). About 2 min.

    ./avc python bench/gearbox_orders.py [--rpm 500 --rpm 1000] [--seeds 3] [--no-ramp]
        [--ramp-seconds 10] [--no-plots] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import numpy as np

from avc_bringup import pipeline, spectra
from avc_bringup.gearbox_report import ORDER_ABOVE_FLOOR_DB, WINDOW_S, gearbox_report
from avc_bringup.presets import (
    GEARBOX_CUTOFF_HZ,
    GEARBOX_FADE_HZ,
    gearbox_run_config,
    mesh_frequency_track,
    rpm_track,
)

ROOT = pathlib.Path(__file__).resolve().parents[1]
OUT = ROOT / 'bench' / 'out'
IMG = ROOT / 'docs' / 'img'
FS = 10_000.0
TEETH = 28
RPMS = (500.0, 750.0, 1000.0, 1250.0, 1500.0)
CONTROL_S = 2.0
#: Run-up: from RAMP_LO to RAMP_HI rpm and back, each leg --ramp-seconds long.
RAMP_LO, RAMP_HI = 500.0, 1500.0
RAMP_WINDOW_S = 0.5
RAMP_ORDERS = tuple(range(1, 20))
#: Fully controlled (reference weight 1): h f_m below the cut-off minus the fade band.
FULL_HZ = GEARBOX_CUTOFF_HZ - GEARBOX_FADE_HZ
#: Ramp windows starting before this [s] are the start-up convergence (left out of one mean).
STARTUP_S = 1.0
SPECTRA_RPMS = (500.0, 1000.0)
PLOT_ORDERS = (2, 4, 6, 7, 12)
LEVELS_DB = (10.0, 15.0)


def _db_power(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    with np.errstate(divide='ignore', invalid='ignore'):
        return 10.0 * np.log10(num / den)


def order_fit(x_ref: np.ndarray, sig: np.ndarray, orders: tuple[int, ...]
              ) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares amplitudes of the orders in ``sig`` (n, K), phase-coherent with the mesh.

    :param x_ref: (n, >= 2) tacho reference whose first pair is order 1 (cos, sin of 2 pi psi
        times its amplitude): its angle is the mesh phase, exact also while the speed changes.
    :returns: (len(orders), K) amplitudes [units of sig] and the (K,) noise floor of the fit,
        2 rms(residual) / sqrt(n) (the rms amplitude a fit returns on noise alone).
    """
    theta = np.arctan2(x_ref[:, 1], x_ref[:, 0])
    basis = np.empty((len(sig), 2 * len(orders)))
    for i, h in enumerate(orders):
        basis[:, 2 * i] = np.cos(h * theta)
        basis[:, 2 * i + 1] = np.sin(h * theta)
    coef, *_ = np.linalg.lstsq(basis, sig, rcond=None)
    amp = np.hypot(coef[0::2], coef[1::2])
    resid = sig - basis @ coef
    floor = 2.0 * np.std(resid, axis=0) / np.sqrt(len(sig))
    return amp, floor


def _fit_orders(f_max: float) -> tuple[int, ...]:
    """Every order below Nyquist at the window's highest mesh frequency."""
    return tuple(range(1, int((FS / 2 - 1.0) // f_max) + 1))


def constant_speed(rpm: float, seed: int, keep: bool) -> dict[str, Any]:
    """One 2 s run at ``rpm``: its gearbox_report segment (and, with ``keep``, the signals of
    the order table's window for the figures, and the fit cross-check)."""
    cfg = gearbox_run_config(seed=seed, duration_s=CONTROL_S, plant_options={'rpm': rpm})
    t0 = time.perf_counter()
    res = pipeline.run(cfg, progress=False)
    wall = time.perf_counter() - t0
    rep = gearbox_report(cfg, res)
    seg = rep['segments'][-1]
    out: dict[str, Any] = {'rpm': rpm, 'seed': seed, 'wall_s': wall, 'diverged': res.diverged,
                           'segment': seg, 'cutoff_hz': rep['cutoff_hz'],
                           'orders_in_reference': list(cfg.plant_options['harmonics'])}
    if keep and not res.diverged:
        f_m = TEETH * rpm / 60.0
        sl = spectra.steady_segment(len(res.e), FS, f_m, WINDOW_S)
        out['e'], out['d'] = res.e[sl].copy(), res.d[sl].copy()
        # the phase-coherent fit (used on the ramp) against the Hann line amplitudes of the
        # report, on the same window: A_d of the fully controlled orders
        orders = [o['order'] for o in seg['orders'] if o['weight'] >= 1.0]
        amp_d, _ = order_fit(res.x[sl], res.d[sl], _fit_orders(f_m))
        hann_d = np.array([o['d_amplitude'] for o in seg['orders'] if o['weight'] >= 1.0])
        diff = 20.0 * np.log10(amp_d[:len(orders)] / hann_d)
        out['fit_vs_hann_d_db_max_abs'] = float(np.max(np.abs(diff)))
    return out


def ramp_run(leg_s: float, seed: int = 0) -> dict[str, Any]:
    """The run-up and run-down (module docstring, 2.), analysed in RAMP_WINDOW_S windows."""
    cfg = gearbox_run_config(seed=seed, duration_s=2 * leg_s,
                             speed_ramps=((0.0, leg_s, RAMP_HI), (leg_s, 2 * leg_s, RAMP_LO)),
                             plant_options={'rpm': RAMP_LO})
    if cfg.plant_options['harmonics'][0] != 1:
        raise RuntimeError('the phase fit needs order 1 first in the reference')
    t0 = time.perf_counter()
    res = pipeline.run(cfg, progress=False)
    wall = time.perf_counter() - t0
    n = len(res.e)
    rpm = rpm_track(cfg, n)
    f_m = np.asarray(mesh_frequency_track(cfg, n))
    w = round(RAMP_WINDOW_S * FS)
    rows = []
    for a in range(0, n - w + 1, w):
        sl = slice(a, a + w)
        e, d = res.e[sl], res.d[sl]
        overall = _db_power(np.mean(d ** 2, axis=0), np.mean(e ** 2, axis=0))
        f_hi = float(np.max(f_m[sl]))
        fit = _fit_orders(f_hi)
        amp_e, floor_e = order_fit(res.x[sl], e, fit)
        amp_d, _ = order_fit(res.x[sl], d, fit)
        att = np.full((len(RAMP_ORDERS), 2), np.nan)
        a_e = np.full((len(RAMP_ORDERS), 2), np.nan)
        a_d = np.full((len(RAMP_ORDERS), 2), np.nan)
        for i, h in enumerate(RAMP_ORDERS):
            if h > len(fit):
                continue
            a_e[i], a_d[i] = amp_e[h - 1], amp_d[h - 1]
            if h * f_hi < FULL_HZ:
                att[i] = 20.0 * np.log10(amp_d[h - 1] / np.maximum(amp_e[h - 1], floor_e))
        rows.append({
            't0_s': a / FS, 't1_s': (a + w) / FS, 'rpm_mean': float(np.mean(rpm[sl])),
            'rpm_min': float(np.min(rpm[sl])), 'rpm_max': float(np.max(rpm[sl])),
            'f_m_span_hz': float(np.ptp(f_m[sl])),
            'overall_db': overall.tolist(),
            'p_e_over_p_d': (np.mean(e ** 2, axis=0) / np.mean(d ** 2, axis=0)).tolist(),
            'p_d': np.mean(d ** 2, axis=0).tolist(), 'p_e': np.mean(e ** 2, axis=0).tolist(),
            'order_att_db': att.tolist(), 'order_d_amp': a_d.tolist(),
            'order_e_amp': a_e.tolist(), 'e_fit_floor': floor_e.tolist(),
            'max_u_n': float(np.max(np.abs(res.u[sl]))),
            'probe_rms_n': float(np.sqrt(np.mean(res.v[sl] ** 2))),
        })
    return {'leg_s': leg_s, 'seed': seed, 'wall_s': wall, 'diverged': res.diverged,
            'simulated_s': cfg.duration_s + cfg.preid_s, 'windows': rows,
            'max_u_n': float(np.max(np.abs(res.u))), 'config': cfg.to_dict(),
            'rpm_trace': rpm[::100].tolist(), 't_trace': (np.arange(0, n, 100) / FS).tolist()}


# --------------------------------------------------------------------------- tables


def _median_worst(vals: list[float]) -> tuple[float, float]:
    return float(np.median(vals)), float(np.min(vals))


def _worst_order(seg: dict[str, Any]) -> tuple[int, int, float] | None:
    """(order, sensor 3/4, attenuation) of the least attenuated weight-1 line standing >=
    ORDER_ABOVE_FLOOR_DB above the floor of e (the acceptance's selection)."""
    best = None
    for o in seg.get('orders', []):
        if o['weight'] < 1.0:
            continue
        for k in range(2):
            if 20.0 * np.log10(o['d_amplitude'][k] / o['e_floor'][k]) < ORDER_ABOVE_FLOOR_DB:
                continue
            if best is None or o['attenuation_db'][k] < best[2]:
                best = (o['order'], 3 + k, float(o['attenuation_db'][k]))
    return best


def speed_table(runs: list[dict[str, Any]], rpms: tuple[float, ...]) -> list[dict[str, Any]]:
    rows = []
    for rpm in rpms:
        rs = [r for r in runs if r['rpm'] == rpm and 'table' in r]
        ok = [r for r in rs if not r['diverged'] and 'overall_attenuation_db' in r['segment']]
        row: dict[str, Any] = {'rpm': rpm, 'f_m_hz': TEETH * rpm / 60.0,
                               'seeds': [r['seed'] for r in rs],
                               'diverged_seeds': [r['seed'] for r in rs if r['diverged']]}
        if ok:
            segs = [r['segment'] for r in ok]
            att = np.array([s['overall_attenuation_db'] for s in segs])
            lim = segs[0].get('limit_db')
            conv = [s['converged_after_s'] for s in segs]
            worst = [(_worst_order(s), r['seed']) for s, r in zip(segs, ok, strict=True)]
            worst = [(w, sd) for w, sd in worst if w is not None]
            wo = min(worst, key=lambda x: x[0][2]) if worst else None
            row.update({
                'overall_db_median': np.median(att, axis=0).tolist(),
                'overall_db_worst': np.min(att, axis=0).tolist(),
                'overall_db_per_seed': att.tolist(),
                'limit_db': lim,
                'median_minus_limit_db': (np.median(att, axis=0) - lim).tolist() if lim else None,
                'worst_minus_limit_db': (np.min(att, axis=0) - lim).tolist() if lim else None,
                'converged_after_s': conv,
                'max_u_n': max(s['max_drive_n'] for s in segs),
                'drive_at_limit': any(s['drive_at_limit'] for s in segs),
                'probe_gain_drop_db': [s['probe_gain_db_drop'] for s in segs],
                'worst_order': None if wo is None else {
                    'order': wo[0][0], 'sensor': f's{wo[0][1]}', 'attenuation_db': wo[0][2],
                    'seed': wo[1]},
                'worst_order_per_seed': [None if w is None else list(w) for w, _ in worst],
                'orders_full_weight': [o['order'] for o in segs[0]['orders']
                                       if o['weight'] >= 1.0],
                'wall_s': [r['wall_s'] for r in ok],
            })
        rows.append(row)
    return rows


def print_speed_table(rows: list[dict[str, Any]], n_seeds: int) -> None:
    print(f'1. Constant speed, {CONTROL_S:g} s of control, seeds 0..{n_seeds - 1}: overall '
          f'attenuation [dB] at s3/s4 over the last {WINDOW_S:g} s (positive = reduced)')
    print(f'{"rpm":>5} {"f_m":>6} | {"s3 med":>6} {"worst":>6} {"s4 med":>6} {"worst":>6} | '
          f'{"limit s3":>8} {"s4":>5} | {"-lim s3":>7} {"s4":>5} | {"conv med":>8} {"max":>5} | '
          f'{"max|u|":>6} | {"probe":>6} | worst order (weight 1)')
    for r in rows:
        if 'overall_db_median' not in r:
            print(f'{r["rpm"]:5.0f} {r["f_m_hz"]:6.1f} | all seeds diverged '
                  f'{r["diverged_seeds"]}')
            continue
        med, wst, lim = r['overall_db_median'], r['overall_db_worst'], r['limit_db']
        dl = r['median_minus_limit_db']
        conv = [c for c in r['converged_after_s'] if c is not None]
        never = len(conv) < len(r['converged_after_s'])
        c_med = f'{np.median(conv):6.2f} s' if conv else '   never'
        c_max = 'never' if never else f'{max(conv):4.2f}'
        drop = [p for p in r['probe_gain_drop_db'] if p is not None]
        wo = r['worst_order']
        wo_s = (f'h={wo["order"]} {wo["sensor"]} {wo["attenuation_db"]:5.1f} dB (seed '
                f'{wo["seed"]})' if wo else '-')
        flag = (f'  DIVERGED seeds {r["diverged_seeds"]}' if r['diverged_seeds'] else '') + (
            '  DRIVE AT LIMIT' if r['drive_at_limit'] else '')
        print(f'{r["rpm"]:5.0f} {r["f_m_hz"]:6.1f} | {med[0]:6.1f} {wst[0]:6.1f} {med[1]:6.1f} '
              f'{wst[1]:6.1f} | {lim[0]:8.1f} {lim[1]:5.1f} | {dl[0]:+7.1f} {dl[1]:+5.1f} | '
              f'{c_med:>8} {c_max:>5} | {r["max_u_n"]:6.1f} | '
              f'{-np.median(drop):+4.0f} dB | {wo_s}' + flag)
    print('limit: harmonic_limit at the speed (every order below the cut-off cancelled by LS '
          'forces, harmonic-balance fixed point, on the simulated plant); -lim: median result '
          'minus limit [dB] (0 = at the limit); conv: converged-after [s] from the start of '
          'control (overall >= 15 dB at both sensors in every later 0.1 s window), median and '
          'max over seeds; max|u|: largest |u| [N] in the window, over seeds; probe: change of '
          'the probe rms from the first frame of control to the window, median over seeds; '
          f'worst order: least attenuated weight-1 line (h f_m < {FULL_HZ:g} Hz) standing >= '
          f'{ORDER_ABOVE_FLOOR_DB:g} dB above the floor of e, over seeds and sensors '
          '(floor-limited figure)')


def ramp_summary(ramp: dict[str, Any]) -> dict[str, Any]:
    ws = ramp['windows']
    t0 = np.array([w['t0_s'] for w in ws])
    att = np.array([w['overall_db'] for w in ws])  # (W, 2)
    ratio = np.array([w['p_e_over_p_d'] for w in ws])
    p_d, p_e = np.array([w['p_d'] for w in ws]), np.array([w['p_e'] for w in ws])
    out: dict[str, Any] = {}
    for name, sel in (('all', np.ones(len(ws), bool)), ('after_startup', t0 >= STARTUP_S)):
        out[name] = {
            'windows': int(sel.sum()),
            'mean_of_db': att[sel].mean(axis=0).tolist(),
            'db_of_mean_power_ratio': (-10.0 * np.log10(ratio[sel].mean(axis=0))).tolist(),
            'db_of_energy_ratio': _db_power(p_d[sel].sum(axis=0), p_e[sel].sum(axis=0)).tolist(),
            'min_db': att[sel].min(axis=0).tolist(),
            'min_at_s': [float(t0[sel][int(np.argmin(att[sel][:, k]))]) for k in range(2)],
        }
    reached = np.nonzero(np.all(att >= LEVELS_DB[0], axis=1))[0]
    first = int(reached[0]) if len(reached) else len(ws)
    below: dict[str, list[dict[str, Any]]] = {}
    for lev in LEVELS_DB:
        below[f'{lev:g}'] = [
            {'t0_s': w['t0_s'], 't1_s': w['t1_s'], 'rpm_mean': w['rpm_mean'],
             'overall_db': w['overall_db']}
            for i, w in enumerate(ws) if i >= first and min(w['overall_db']) < lev]
    out['first_window_at_10db_s'] = float(ws[first]['t1_s']) if first < len(ws) else None
    out['windows_below_db_after_first_10db'] = below
    # per order: over the windows where it is fully controlled, after the start-up
    orders = []
    oatt = np.array([w['order_att_db'] for w in ws])  # (W, H, 2)
    for i, h in enumerate(RAMP_ORDERS):
        vals = oatt[t0 >= STARTUP_S, i]
        ok = ~np.isnan(vals[:, 0])
        if not ok.any():
            orders.append({'order': h, 'windows': 0})
            continue
        v = vals[ok]
        rpm_w = np.array([w['rpm_mean'] for w in ws])[t0 >= STARTUP_S][ok]
        orders.append({'order': h, 'windows': int(ok.sum()),
                       'rpm_range': [float(rpm_w.min()), float(rpm_w.max())],
                       'median_db': np.median(v, axis=0).tolist(),
                       'min_db': v.min(axis=0).tolist(),
                       'min_at_rpm': [float(rpm_w[int(np.argmin(v[:, k]))]) for k in range(2)]})
    out['orders'] = orders
    return out


def print_ramp(ramp: dict[str, Any], summ: dict[str, Any]) -> None:
    leg = ramp['leg_s']
    print(f'\n2. Run-up {RAMP_LO:g} -> {RAMP_HI:g} rpm in {leg:g} s, then back to {RAMP_LO:g} '
          f'rpm in {leg:g} s (seed {ramp["seed"]}), {RAMP_WINDOW_S:g} s windows; '
          f'wall {ramp["wall_s"]:.1f} s for {ramp["simulated_s"]:g} s simulated (plant + twin)'
          + ('  DIVERGED' if ramp['diverged'] else ''))
    print('   overall [dB] (positive = reduced); orders: attenuation [dB], the lower of s3/s4, '
          f'where h f_m < {FULL_HZ:g} Hz over the whole window (else "."); phase-coherent fit')
    hdr = ''.join(f'{h:>4}' for h in RAMP_ORDERS)
    print(f'{"t [s]":>11} {"rpm":>11} {"df_m":>5} {"s3":>5} {"s4":>5} {"|u|":>5} |{hdr}')
    for w in ramp['windows']:
        o = np.array(w['order_att_db'])
        cells = ''.join('   .' if np.isnan(o[i, 0]) else f'{min(o[i]):4.0f}'
                        for i in range(len(RAMP_ORDERS)))
        print(f'{w["t0_s"]:5.1f}-{w["t1_s"]:4.1f}  {w["rpm_min"]:5.0f}-{w["rpm_max"]:4.0f} '
              f'{w["f_m_span_hz"]:5.1f} {w["overall_db"][0]:5.1f} {w["overall_db"][1]:5.1f} '
              f'{w["max_u_n"]:5.0f} |{cells}')
    print('   df_m: span of f_m in the window [Hz]; |u|: max drive [N] in the window')
    for name, label in (('all', 'all windows'),
                        ('after_startup', f'windows from {STARTUP_S:g} s on (start-up left '
                                          'out)')):
        s = summ[name]
        print(f'   mean over {label} ({s["windows"]}): mean of the window dB values '
              f's3 {s["mean_of_db"][0]:.1f} / s4 {s["mean_of_db"][1]:.1f} dB; dB of the mean '
              f'power ratio P_e/P_d s3 {s["db_of_mean_power_ratio"][0]:.1f} / s4 '
              f'{s["db_of_mean_power_ratio"][1]:.1f} dB; dB of the energy ratio sum P_d / sum '
              f'P_e s3 {s["db_of_energy_ratio"][0]:.1f} / s4 {s["db_of_energy_ratio"][1]:.1f} '
              f'dB; lowest window s3 {s["min_db"][0]:.1f} dB at {s["min_at_s"][0]:.1f} s, s4 '
              f'{s["min_db"][1]:.1f} dB at {s["min_at_s"][1]:.1f} s')
    print(f'   first window with >= 10 dB at both sensors ends at '
          f'{summ["first_window_at_10db_s"]} s')
    for lev, rows in summ['windows_below_db_after_first_10db'].items():
        if not rows:
            print(f'   after it, no window below {lev} dB')
        else:
            print(f'   after it, windows below {lev} dB: ' + '; '.join(
                f'{r["t0_s"]:.1f}-{r["t1_s"]:.1f} s ({r["rpm_mean"]:.0f} rpm, '
                f'{r["overall_db"][0]:.1f}/{r["overall_db"][1]:.1f} dB)' for r in rows))
    print(f'   per order, windows from {STARTUP_S:g} s on where fully controlled: median / '
          'lowest attenuation [dB] s3, s4 (at rpm)')
    for o in summ['orders']:
        if not o['windows']:
            print(f'   h={o["order"]:2d}: never fully controlled')
            continue
        print(f'   h={o["order"]:2d} ({o["windows"]:2d} windows, {o["rpm_range"][0]:4.0f}-'
              f'{o["rpm_range"][1]:4.0f} rpm): s3 {o["median_db"][0]:5.1f} / '
              f'{o["min_db"][0]:5.1f} ({o["min_at_rpm"][0]:4.0f}), s4 {o["median_db"][1]:5.1f} / '
              f'{o["min_db"][1]:5.1f} ({o["min_at_rpm"][1]:4.0f})')


# --------------------------------------------------------------------------- figures


def _plt() -> Any:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    plt.rcParams.update({'font.size': 11, 'axes.titlesize': 11, 'legend.fontsize': 10})
    return plt


def _db_amp(a: np.ndarray) -> np.ndarray:
    with np.errstate(divide='ignore'):
        return 20.0 * np.log10(np.maximum(a, 1e-12))


def fig_spectra(keep: dict[float, dict[str, Any]]) -> str:
    plt = _plt()
    fig, axes = plt.subplots(len(keep), 2, figsize=(14, 4.2 * len(keep)), squeeze=False,
                             sharex=True)
    for row, (rpm, r) in enumerate(sorted(keep.items())):
        seg = r['segment']
        f_m = TEETH * rpm / 60.0
        f, sd = spectra.amplitude_spectrum(r['d'], FS)
        _, se = spectra.amplitude_spectrum(r['e'], FS)
        for k in range(2):
            ax = axes[row, k]
            ax.fill_between(f, -140, _db_amp(sd[:, k]), color='0.72', lw=0,
                            label='uncontrolled d')
            ax.plot(f, _db_amp(se[:, k]), color='C3', lw=0.7, label='controlled e')
            ax.axvspan(FULL_HZ, r['cutoff_hz'], color='C0', alpha=0.08, lw=0,
                       label=f'fade band {FULL_HZ / 1e3:g}-{r["cutoff_hz"] / 1e3:g} kHz')
            ax.axvline(r['cutoff_hz'], color='C0', lw=1.2, ls='--',
                       label=f'cut-off {r["cutoff_hz"] / 1e3:g} kHz')
            for o in seg['orders']:
                ax.axvline(o['f_hz'], color='k', lw=0.4, alpha=0.5, zorder=0)
                ax.text(o['f_hz'], 17, str(o['order']), ha='center', va='bottom', fontsize=8)
            att, lim = seg['overall_attenuation_db'][k], seg['limit_db'][k]
            ax.set_title(f'{rpm:g} rpm (f_m {f_m:.1f} Hz), s{3 + k}: overall {att:.1f} dB '
                         f'(limit {lim:.1f} dB)', pad=16)
            ax.set_xlim(0, 5000)
            ax.set_ylim(-120, 15)
            ax.set_ylabel('amplitude [dB re 1 m/s²]')
            ax.grid(alpha=0.3, lw=0.5)
        axes[row, 0].legend(loc='lower left', fontsize=9, ncol=2, framealpha=0.9)
    for ax in axes[-1]:
        ax.set_xlabel('frequency [Hz]')
    n = len(keep[next(iter(keep))]['d'])
    fig.suptitle(f'Error acceleration spectra, every mesh order below the cut-off controlled: '
                 f'last {n / FS:.2f} s of {CONTROL_S:g} s of control, Hann, seed 0 '
                 '(numbers: mesh orders in the reference)', fontsize=12)
    fig.tight_layout()
    return _save(fig, 'gearbox-orders-spectra.png')


def fig_bars(keep: dict[float, dict[str, Any]]) -> str:
    plt = _plt()
    fig, axes = plt.subplots(len(keep), 2, figsize=(14, 4.2 * len(keep)), squeeze=False)
    bottom = -110.0
    for row, (rpm, r) in enumerate(sorted(keep.items())):
        seg = r['segment']
        orders = [o for o in seg['orders']]
        h = np.array([o['order'] for o in orders])
        for k in range(2):
            ax = axes[row, k]
            a_d = _db_amp(np.array([o['d_amplitude'][k] for o in orders]))
            a_e = _db_amp(np.array([o['e_amplitude'][k] for o in orders]))
            fl = _db_amp(np.array([o['e_floor'][k] for o in orders]))
            ax.bar(h - 0.2, a_d - bottom, 0.4, bottom=bottom, color='0.6', label='uncontrolled d')
            ax.bar(h + 0.2, a_e - bottom, 0.4, bottom=bottom, color='C3', label='controlled e')
            ax.plot(h, fl, '_', color='k', ms=14, mew=1.5, label='noise floor of e')
            for o, x in zip(orders, h, strict=True):
                if o['weight'] < 1.0:
                    ax.text(x, bottom + 3, f'w {o["weight"]:.2f}', ha='center', fontsize=8,
                            rotation=90, va='bottom', color='w')
            ax.set_xticks(h)
            ax.set_xlim(h[0] - 0.7, h[-1] + 0.7)
            ax.set_ylim(bottom, 15)
            ax.set(xlabel='mesh order h (line at h f_m)', ylabel='line amplitude [dB re 1 m/s²]')
            att = seg['overall_attenuation_db'][k]
            ax.set_title(f'{rpm:g} rpm (f_m {TEETH * rpm / 60:.1f} Hz), s{3 + k}: overall '
                         f'{att:.1f} dB')
            ax.grid(axis='y', alpha=0.3, lw=0.5)
        axes[row, 0].legend(loc='lower left', fontsize=9, ncol=3, framealpha=0.9)
    fig.suptitle(f'Mesh-order line amplitudes (Hann, last {WINDOW_S:g} s of {CONTROL_S:g} s of '
                 'control, seed 0); w: reference weight in the fade band below the cut-off',
                 fontsize=12)
    fig.tight_layout()
    return _save(fig, 'gearbox-orders-bars.png')


def fig_ramp(ramp: dict[str, Any], limits: dict[float, list[float]]) -> str:
    plt = _plt()
    ws = ramp['windows']
    leg = ramp['leg_s']
    tc = np.array([(w['t0_s'] + w['t1_s']) / 2 for w in ws])
    att = np.array([w['overall_db'] for w in ws])
    fig, axes = plt.subplots(3, 1, figsize=(11, 11),
                             gridspec_kw={'height_ratios': [1, 1.6, 1.8]})
    ax = axes[0]
    ax.plot(ramp['t_trace'], ramp['rpm_trace'], 'k', lw=1.2)
    ax.set(xlabel='time from the start of control [s]', ylabel='shaft speed [rpm]',
           xlim=(0, 2 * leg), title=f'Run-up {RAMP_LO:g} -> {RAMP_HI:g} rpm in {leg:g} s and '
           f'back (f_m {TEETH * RAMP_LO / 60:.0f}-{TEETH * RAMP_HI / 60:.0f} Hz), seed '
           f'{ramp["seed"]}')
    ax.grid(alpha=0.3, lw=0.5)
    ax2 = ax.twinx()
    lo, hi = ax.get_ylim()
    ax2.set_ylim(lo * TEETH / 60, hi * TEETH / 60)
    ax2.set_ylabel('f_m [Hz]')
    ax = axes[1]
    for k in range(2):
        ax.step(np.r_[[w['t0_s'] for w in ws], ws[-1]['t1_s']], np.r_[att[:, k], att[-1, k]],
                where='post', color=f'C{k}', lw=1.5, label=f's{3 + k}')
    for lev in LEVELS_DB:
        ax.axhline(lev, color='k', ls='--', lw=0.9 if lev == 10 else 0.7,
                   alpha=1.0 if lev == 10 else 0.6)
        ax.text(2 * leg - 0.1, lev + 0.3, f'{lev:g} dB', ha='right', va='bottom', fontsize=9)
    if limits:
        for i, (rpm, lim) in enumerate(sorted(limits.items())):
            frac = (rpm - RAMP_LO) / (RAMP_HI - RAMP_LO)
            if not 0.0 <= frac <= 1.0:
                continue
            ts = [frac * leg, (2.0 - frac) * leg]
            for k in range(2):
                ax.plot(ts, [lim[k]] * 2, 'v^'[k], color=f'C{k}', mfc='none', ms=7, ls='none',
                        label=(f'limit at constant speed, s{3 + k}' if i == 0 else None))
    ax.set(xlabel='time from the start of control [s]', ylabel='overall attenuation [dB]',
           xlim=(0, 2 * leg), title=f'Overall attenuation at the error sensors, '
           f'{RAMP_WINDOW_S:g} s windows (positive = reduced)')
    ax.set_ylim(min(0.0, np.nanmin(att) - 1), max(25.0, np.nanmax(att) + 2))
    ax.legend(loc='lower center', ncol=4, fontsize=9)
    ax.grid(alpha=0.3, lw=0.5)
    ax = axes[2]
    rpm_w = np.array([w['rpm_mean'] for w in ws])
    oatt = np.array([w['order_att_db'] for w in ws])  # (W, H, 2)
    t0 = np.array([w['t0_s'] for w in ws])
    up = (tc <= leg) & (t0 >= STARTUP_S)
    down = tc > leg
    for c, h in enumerate(PLOT_ORDERS):
        i = RAMP_ORDERS.index(h)
        worst = np.min(oatt[:, i, :], axis=1)
        ax.plot(rpm_w[up], worst[up], 'o-', color=f'C{c}', ms=4, lw=1.2,
                label=f'h = {h}, up')
        ax.plot(rpm_w[down], worst[down], 's--', color=f'C{c}', ms=4, lw=1.0, mfc='none',
                label=f'h = {h}, down')
    ax.set(xlabel='shaft speed, window mean [rpm]', ylabel='order attenuation [dB]',
           xlim=(RAMP_LO - 20, RAMP_HI + 20),
           title=f'Per-order attenuation, lower of s3/s4, while h f_m < {FULL_HZ:g} Hz (weight 1); '
           f'phase-coherent LS fit per {RAMP_WINDOW_S:g} s window, down to its noise floor')
    ax.legend(ncol=5, fontsize=9, loc='lower center')
    ax.grid(alpha=0.3, lw=0.5)
    fig.tight_layout()
    return _save(fig, 'gearbox-orders-rampup.png')


def _save(fig: Any, name: str) -> str:
    import matplotlib.pyplot as plt

    IMG.mkdir(parents=True, exist_ok=True)
    path = IMG / name
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return str(path.relative_to(ROOT))


# --------------------------------------------------------------------------- main


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--rpm', type=float, action='append',
                    help=f'speed [rpm], repeatable (default {", ".join(f"{r:g}" for r in RPMS)})')
    ap.add_argument('--seeds', type=int, default=3, help='seeds 0..N-1 per speed (default 3)')
    ap.add_argument('--no-ramp', action='store_true', help='skip the run-up')
    ap.add_argument('--ramp-seconds', type=float, default=10.0,
                    help='length of each leg of the run-up [s] (default 10)')
    ap.add_argument('--no-plots', action='store_true', help='no figures')
    ap.add_argument('--workers', type=int, default=2, help='processes (1 or 2; default 2)')
    args = ap.parse_args()
    rpms = tuple(args.rpm) if args.rpm else RPMS
    workers = min(max(args.workers, 1), 2)
    seeds = tuple(range(max(args.seeds, 1)))
    t_start = time.perf_counter()
    tasks = [(rpm, s, s == 0 and rpm in SPECTRA_RPMS, True) for rpm in rpms for s in seeds]
    if not args.no_plots:  # the figures' operating points, even when not in the table
        tasks += [(rpm, 0, True, False) for rpm in SPECTRA_RPMS if rpm not in rpms]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        ramp_fut = None if args.no_ramp else pool.submit(ramp_run, args.ramp_seconds)
        futs = [(pool.submit(constant_speed, rpm, s, keep), table)
                for rpm, s, keep, table in tasks]
        runs = []
        for fut, table in futs:
            r = fut.result()
            if table:
                r['table'] = True
            runs.append(r)
        ramp = ramp_fut.result() if ramp_fut is not None else None
    wall = time.perf_counter() - t_start
    rows = speed_table(runs, rpms)
    print_speed_table(rows, len(seeds))
    checks = [r['fit_vs_hann_d_db_max_abs'] for r in runs if 'fit_vs_hann_d_db_max_abs' in r]
    if checks:
        print(f'check: phase-coherent LS fit vs Hann line amplitude of d (weight-1 orders, the '
              f'same window, seed 0 at {", ".join(f"{r:g}" for r in SPECTRA_RPMS)} rpm): '
              f'largest difference {max(checks):.2f} dB')
    summ = None
    if ramp is not None:
        summ = ramp_summary(ramp)
        print_ramp(ramp, summ)
    figures: list[str] = []
    if not args.no_plots:
        keep = {r['rpm']: r for r in runs if 'e' in r}
        if keep:
            figures += [fig_spectra(keep), fig_bars(keep)]
        if ramp is not None:
            limits = {r['rpm']: r['limit_db'] for r in rows if r.get('limit_db')}
            figures.append(fig_ramp(ramp, limits))
        print('\nfigures:', ', '.join(figures))
    print(f'wall {wall:.0f} s for {len(tasks)} constant-speed runs'
          + ('' if ramp is None else ' and the run-up') + f' on {workers} workers')
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    payload: dict[str, Any] = {
        'sign': 'positive dB = reduced',
        'constant_speed': rows,
        'constant_speed_runs': [{k: v for k, v in r.items() if k not in ('e', 'd')}
                                for r in runs],
        'fit_vs_hann_d_db_max_abs': checks,
        'ramp': ramp, 'ramp_summary': summ,
        'figures': figures, 'rpms': rpms, 'seeds': seeds, 'control_s': CONTROL_S,
        'window_s': WINDOW_S, 'ramp_window_s': RAMP_WINDOW_S, 'full_weight_below_hz': FULL_HZ,
        'cutoff_hz': GEARBOX_CUTOFF_HZ, 'wall_s': wall, 'workers': workers,
        'openblas_threads': os.environ.get('OPENBLAS_NUM_THREADS'), 'loadavg': load,
        'machine': platform.machine(), 'cpus': os.cpu_count(),
        'python': platform.python_version(),
    }
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / 'gearbox_orders.json'
    path.write_text(json.dumps(payload, indent=1, default=float))
    print(f'wrote {path}')
    ok = all(not r['diverged_seeds'] for r in rows) and (ramp is None or not ramp['diverged'])
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
