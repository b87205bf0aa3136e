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
import warnings
from concurrent.futures import ProcessPoolExecutor
from typing import Any

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import numpy as np

from avc_bringup import pipeline, spectra
from avc_bringup.gearbox_report import (
    ORDER_ABOVE_FLOOR_DB,
    REQUIRED_OVERALL_DB,
    WINDOW_S,
    gearbox_report,
)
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
PLOT_ORDERS = (2, 4, 6, 8, 11)
LEVELS_DB = (10.0, 15.0)
#: Degree of the order envelopes of the tracker (order_powers).
FIT_DEGREE = 3
#: Aliases of orders above fs/2 are marked in the spectra where d exceeds this [dB re 1 m/s^2].
ALIAS_MARK_DB = -45.0


def _db_power(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    with np.errstate(divide='ignore', invalid='ignore'):
        return 10.0 * np.log10(num / den)


def order_powers(x_ref: np.ndarray, sig: np.ndarray, orders: tuple[float, ...],
                 degree: int = FIT_DEGREE) -> np.ndarray:
    """Power of each order's component of ``sig`` (n, K) over the window, phase-coherent with
    the mesh (a Vold-Kalman-like order tracker in one least-squares solve).

    Every order o is modelled as (a(t) cos + b(t) sin)(o theta), theta the unwrapped mesh phase
    [rad] read from the order-1 pair of the tacho reference ``x_ref`` (exact also while the speed
    changes), a and b Legendre polynomials of ``degree`` in time: the order's envelope may vary
    within the window (a resonance passed in a ramp, the controller's frame-wise updates), up to
    about (degree + 1) / (2 T) Hz. Integer orders above fs/2 fit their aliases; half-integer
    orders (no mesh content) measure the noise along the track.

    :returns: (len(orders), K) mean square of each fitted component [units of sig squared].
    """
    n = len(sig)
    theta = np.unwrap(np.arctan2(x_ref[:, 1], x_ref[:, 0]))
    t = np.linspace(-1.0, 1.0, n)
    env = np.stack([np.polynomial.legendre.Legendre.basis(p)(t) for p in range(degree + 1)], 1)
    m = 2 * (degree + 1)
    basis = np.empty((n, m * len(orders)))
    for i, o in enumerate(orders):
        basis[:, i * m:i * m + degree + 1] = env * np.cos(o * theta)[:, None]
        basis[:, i * m + degree + 1:(i + 1) * m] = env * np.sin(o * theta)[:, None]
    gram = basis.T @ basis
    try:
        coef = np.linalg.solve(gram, basis.T @ sig)
    except np.linalg.LinAlgError:  # two tracks coincide over the whole window
        coef = np.linalg.lstsq(gram, basis.T @ sig, rcond=1e-12)[0]
    out = np.empty((len(orders), sig.shape[1]))
    for i in range(len(orders)):
        c = coef[i * m:(i + 1) * m]
        out[i] = np.einsum('ik,ij,jk->k', c, gram[i * m:(i + 1) * m, i * m:(i + 1) * m], c) / n
    return out


def fitted_orders(f_max: float, full_hz: float = FULL_HZ) -> tuple[tuple[int, ...], tuple[float,
                                                                                          ...]]:
    """(integer orders up to h f_max < fs, i.e. with their first alias; half orders next to
    every order whose h f_max < ``full_hz`` (the noise floors of the analysed orders))."""
    ints = tuple(range(1, int((FS - 1.0) // f_max) + 1))
    n_full = int(full_hz // f_max) + 1
    halves = tuple(h + 0.5 for h in range(0, n_full + 1))
    return ints, halves


def order_table(x_ref: np.ndarray, e: np.ndarray, d: np.ndarray, f_max: float,
                orders: tuple[int, ...]) -> dict[str, np.ndarray]:
    """Amplitude-equivalent sqrt(2 P) of d and e per order, the floor of e (from the half
    orders h +- 0.5), and the attenuation 10 log10(P_d / max(P_e, floor)) where h f_max <
    FULL_HZ and the line of d stands >= ORDER_ABOVE_FLOOR_DB above the floor (else NaN)."""
    ints, halves = fitted_orders(f_max)
    allo = ints + halves
    p = order_powers(x_ref, np.concatenate([e, d], axis=1), allo)
    pe, pd = p[:, :2], p[:, 2:]
    half = {o: pe[len(ints) + i] for i, o in enumerate(halves)}
    k = len(orders)
    out = {name: np.full((k, 2), np.nan) for name in ('a_e', 'a_d', 'floor', 'att')}
    for i, h in enumerate(orders):
        if h > len(ints):
            continue
        out['a_e'][i], out['a_d'][i] = np.sqrt(2 * pe[h - 1]), np.sqrt(2 * pd[h - 1])
        if h * f_max < FULL_HZ:
            fl = 0.5 * (half[h - 0.5] + half[h + 0.5])
            out['floor'][i] = np.sqrt(2 * fl)
            att = 10.0 * np.log10(pd[h - 1] / np.maximum(pe[h - 1], fl))
            ok = pd[h - 1] >= fl * 10 ** (ORDER_ABOVE_FLOOR_DB / 10)
            out['att'][i] = np.where(ok, att, np.nan)
    out['p_e_orders'], out['p_d_orders'] = pe[:len(ints)], pd[:len(ints)]
    return out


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
        # the order tracker of the ramp against the Hann line amplitudes of the report, on
        # the same window: A_d of the fully controlled orders
        full = [o['order'] for o in seg['orders'] if o['weight'] >= 1.0]
        tab = order_table(res.x[sl], res.e[sl], res.d[sl], f_m, tuple(full))
        hann_d = np.array([o['d_amplitude'] for o in seg['orders'] if o['weight'] >= 1.0])
        out['fit_vs_hann_d_db_max_abs'] = float(np.max(np.abs(
            20.0 * np.log10(tab['a_d'] / hann_d))))
    return out


def ramp_run(leg_s: float, seed: int = 0) -> dict[str, Any]:
    """The run-up and run-down (module docstring, 2.), analysed in RAMP_WINDOW_S windows."""
    from scipy.signal import lfilter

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
    # the probe's own share of e: v through the linearised secondary path (K, J, L)
    e_probe = np.zeros_like(res.e)
    if res.s_true is not None:
        for k in range(res.e.shape[1]):
            for j in range(res.v.shape[1]):
                e_probe[:, k] += lfilter(res.s_true[k, j], 1.0, res.v[:, j])
    w = round(RAMP_WINDOW_S * FS)
    rows = []
    for a in range(0, n - w + 1, w):
        sl = slice(a, a + w)
        e, d = res.e[sl], res.d[sl]
        p_e, p_d = np.mean(e ** 2, axis=0), np.mean(d ** 2, axis=0)
        f_lo, f_hi = float(np.min(f_m[sl])), float(np.max(f_m[sl]))
        tab = order_table(res.x[sl], e, d, f_hi, RAMP_ORDERS)
        # where the power of e is: the order groups (integer orders up to fs, aliases
        # included), the probe's share, the rest
        hs = np.arange(1, len(tab['p_e_orders']) + 1)
        full = hs * f_hi < FULL_HZ
        ref = hs * f_lo < GEARBOX_CUTOFF_HZ
        pe_o = tab['p_e_orders']
        top = int(np.argmax(pe_o[:, 0] + pe_o[:, 1]))
        rows.append({
            't0_s': a / FS, 't1_s': (a + w) / FS, 'rpm_mean': float(np.mean(rpm[sl])),
            'rpm_min': float(np.min(rpm[sl])), 'rpm_max': float(np.max(rpm[sl])),
            'f_m_span_hz': f_hi - f_lo,
            'overall_db': _db_power(p_d, p_e).tolist(),
            'p_e_over_p_d': (p_e / p_d).tolist(), 'p_d': p_d.tolist(), 'p_e': p_e.tolist(),
            'order_att_db': tab['att'].tolist(), 'order_d_amp': tab['a_d'].tolist(),
            'order_e_amp': tab['a_e'].tolist(), 'order_e_floor': tab['floor'].tolist(),
            'p_e_share': {
                'full_weight_orders': (pe_o[full].sum(axis=0) / p_e).tolist(),
                'fade_band_orders': (pe_o[ref & ~full].sum(axis=0) / p_e).tolist(),
                'uncontrolled_orders_and_aliases': (pe_o[~ref].sum(axis=0) / p_e).tolist(),
                'probe_response': (np.mean(e_probe[sl] ** 2, axis=0) / p_e).tolist()},
            'top_e_order': {'order': int(hs[top]),
                            'share': ((pe_o[top]).sum() / p_e.sum()).item()},
            'max_u_n': float(np.max(np.abs(res.u[sl]))),
            'probe_rms_n': float(np.sqrt(np.mean(res.v[sl] ** 2))),
        })
    return {'leg_s': leg_s, 'seed': seed, 'wall_s': wall, 'diverged': res.diverged,
            'simulated_s': cfg.duration_s + cfg.preid_s, 'windows': rows,
            'max_u_n': float(np.max(np.abs(res.u))), 'config': cfg.to_dict(),
            'fit_degree': FIT_DEGREE,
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
    for r in rows:
        conv = r.get('converged_after_s') or []
        lim = r.get('limit_db')
        if None in conv and lim and min(lim) < REQUIRED_OVERALL_DB + 1.0:
            print(f'note: {r["rpm"]:g} rpm "never" converged: the criterion is >= '
                  f'{REQUIRED_OVERALL_DB:g} dB at both sensors, and the limit there is only '
                  f'{lim[0]:.1f} / {lim[1]:.1f} dB')
    print('limit: harmonic_limit at the speed (every order below the cut-off cancelled by LS '
          'forces, harmonic-balance fixed point, on the simulated plant); -lim: median result '
          'minus limit [dB] (0 = at the limit); conv: converged-after [s] from the start of '
          'control (overall >= 15 dB at both sensors in every later 0.1 s window), median and '
          'max over seeds; max|u|: largest |u| [N] in the window, over seeds; probe: change of '
          'the probe rms from the first frame of control to the window, median over seeds; '
          f'worst order: least attenuated weight-1 line (h f_m < {FULL_HZ:g} Hz) standing >= '
          f'{ORDER_ABOVE_FLOOR_DB:g} dB above the floor of e, over seeds and sensors '
          '(floor-limited figure)')


def _intervals(ws: list[dict[str, Any]], bad: np.ndarray) -> list[dict[str, Any]]:
    """Contiguous runs of flagged windows: times, rpm range, the lowest overall dB."""
    out: list[dict[str, Any]] = []
    for i in np.nonzero(bad)[0]:
        w = ws[i]
        if out and out[-1]['last'] == i - 1:
            cur = out[-1]
            cur.update(last=int(i), t1_s=w['t1_s'], rpm_min=min(cur['rpm_min'], w['rpm_min']),
                       rpm_max=max(cur['rpm_max'], w['rpm_max']),
                       lowest_db=min(cur['lowest_db'], min(w['overall_db'])))
        else:
            out.append({'last': int(i), 't0_s': w['t0_s'], 't1_s': w['t1_s'],
                        'rpm_min': w['rpm_min'], 'rpm_max': w['rpm_max'],
                        'lowest_db': min(w['overall_db'])})
    for cur in out:
        del cur['last']
    return out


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
    out['first_window_at_10db_end_s'] = float(ws[reached[0]]['t1_s']) if len(reached) else None
    later = t0 >= STARTUP_S
    out['below_db_from_startup'] = {
        f'{lev:g}': {'intervals': _intervals(ws, later & (att.min(axis=1) < lev)),
                     'seconds': float(np.sum(later & (att.min(axis=1) < lev)) * RAMP_WINDOW_S),
                     'of_seconds': float(np.sum(later) * RAMP_WINDOW_S)}
        for lev in LEVELS_DB}
    # where the power of e is, over the windows below 10 dB and the others (from the start-up)
    low = later & (att.min(axis=1) < LEVELS_DB[0])
    shares = {}
    for name, sel in (('below_10db', low), ('at_or_above_10db', later & ~low)):
        if sel.any():
            shares[name] = {key: float(np.mean([np.mean(ws[i]['p_e_share'][key])
                                                for i in np.nonzero(sel)[0]]))
                            for key in ws[0]['p_e_share']}
    out['p_e_share_mean'] = shares
    # per order: the windows from the start-up on where it is fully controlled and measurable
    orders = []
    oatt = np.array([w['order_att_db'] for w in ws])  # (W, H, 2)
    ofl = np.array([w['order_e_floor'] for w in ws])
    rpm_w = np.array([w['rpm_mean'] for w in ws])
    for i, h in enumerate(RAMP_ORDERS):
        full = later & ~np.isnan(ofl[:, i, 0])
        row: dict[str, Any] = {'order': h, 'windows_full_weight': int(full.sum())}
        if full.any():
            v = oatt[full, i]
            ok = ~np.isnan(v)
            row['rpm_range'] = [float(rpm_w[full].min()), float(rpm_w[full].max())]
            row['windows_measurable'] = ok.sum(axis=0).tolist()
            row['median_db'] = [float(np.median(v[ok[:, k], k])) if ok[:, k].any() else None
                                for k in range(2)]
            row['min_db'] = [float(np.min(v[ok[:, k], k])) if ok[:, k].any() else None
                             for k in range(2)]
            row['min_at_rpm'] = [float(rpm_w[full][ok[:, k]][int(np.argmin(v[ok[:, k], k]))])
                                 if ok[:, k].any() else None for k in range(2)]
        orders.append(row)
    out['orders'] = orders
    return out


def print_ramp(ramp: dict[str, Any], summ: dict[str, Any]) -> None:
    leg = ramp['leg_s']
    ws = ramp['windows']
    print(f'\n2. Run-up {RAMP_LO:g} -> {RAMP_HI:g} rpm in {leg:g} s, then back to {RAMP_LO:g} '
          f'rpm in {leg:g} s (seed {ramp["seed"]}), {RAMP_WINDOW_S:g} s windows; '
          f'wall {ramp["wall_s"]:.1f} s for {ramp["simulated_s"]:g} s simulated (plant + twin)'
          + ('  DIVERGED' if ramp['diverged'] else ''))
    print('2a. overall attenuation [dB] (positive = reduced) and where the power of e is [% of '
          'P_e, mean of s3/s4]')
    print(f'{"t [s]":>11} {"rpm":>10} {"s3":>6} {"s4":>6} {"max|u|":>7} {"v rms":>7} | '
          f'{"w=1":>4} {"fade":>4} {"unc":>4} {"probe":>5} | top e line')
    for w in ws:
        sh = {k: 100 * np.mean(v) for k, v in w['p_e_share'].items()}
        top = w['top_e_order']
        print(f'{w["t0_s"]:5.1f}-{w["t1_s"]:4.1f}  {w["rpm_min"]:4.0f}-{w["rpm_max"]:4.0f} '
              f'{w["overall_db"][0]:6.1f} {w["overall_db"][1]:6.1f} {w["max_u_n"]:5.0f} N '
              f'{w["probe_rms_n"]:5.2f} N | {sh["full_weight_orders"]:4.0f} '
              f'{sh["fade_band_orders"]:4.0f} {sh["uncontrolled_orders_and_aliases"]:4.0f} '
              f'{sh["probe_response"]:5.0f} | h={top["order"]} {100 * top["share"]:3.0f} %')
    print(f'   w=1: orders with h f_m < {FULL_HZ:g} Hz; fade: in the reference with weight < 1; '
          f'unc: orders not in the reference (h f_m >= {GEARBOX_CUTOFF_HZ:g} Hz, up to fs: '
          'their aliases included); probe: the probe v through the linearised S (it overlaps '
          'the order groups only marginally); top e line: the order with the largest share of '
          'P_e (s3 + s4)')
    for name, label in (('all', 'all windows'),
                        ('after_startup', f'the windows from {STARTUP_S:g} s on (start-up left '
                                          'out)')):
        s = summ[name]
        print(f'   mean over {label} ({s["windows"]}):\n'
              f'     mean of the window dB values    s3 {s["mean_of_db"][0]:5.1f}  s4 '
              f'{s["mean_of_db"][1]:5.1f} dB\n'
              f'     dB of the mean of P_e/P_d        s3 {s["db_of_mean_power_ratio"][0]:5.1f}  '
              f's4 {s["db_of_mean_power_ratio"][1]:5.1f} dB\n'
              f'     (dB of sum P_d / sum P_e          s3 {s["db_of_energy_ratio"][0]:5.1f}  s4 '
              f'{s["db_of_energy_ratio"][1]:5.1f} dB)\n'
              f'     lowest window                    s3 {s["min_db"][0]:5.1f} dB at '
              f'{s["min_at_s"][0]:.1f} s, s4 {s["min_db"][1]:.1f} dB at {s["min_at_s"][1]:.1f} s')
    print(f'   first window with >= {LEVELS_DB[0]:g} dB at both sensors ends at '
          f'{summ["first_window_at_10db_end_s"]} s')
    for lev, b in summ['below_db_from_startup'].items():
        iv = b['intervals']
        print(f'   from {STARTUP_S:g} s on, below {lev} dB at either sensor: {b["seconds"]:g} of '
              f'{b["of_seconds"]:g} s' + (':' if iv else ''))
        for r in iv:
            print(f'     {r["t0_s"]:4.1f}-{r["t1_s"]:4.1f} s  {r["rpm_min"]:4.0f}-'
                  f'{r["rpm_max"]:4.0f} rpm  lowest {r["lowest_db"]:5.1f} dB')
    for name, sh in summ['p_e_share_mean'].items():
        print(f'   P_e shares, mean over the windows {name.replace("_", " ")} (from '
              f'{STARTUP_S:g} s): ' + ', '.join(f'{k.replace("_", " ")} {100 * v:.0f} %'
                                              for k, v in sh.items()))
    print('2b. order attenuation [dB], the lower of s3/s4 (phase-coherent order tracker, '
          f'envelope degree {ramp["fit_degree"]}, down to the floor of e from the half orders); '
          f'".": not fully controlled (h f_m >= {FULL_HZ:g} Hz in the window); "~": the line of '
          f'd is < {ORDER_ABOVE_FLOOR_DB:g} dB above the floor of e (not measurable)')
    print(f'{"t [s]":>11} {"rpm":>10} |' + ''.join(f'{h:>4}' for h in RAMP_ORDERS))
    for w in ws:
        o, fl = np.array(w['order_att_db']), np.array(w['order_e_floor'])
        cells = ''
        for i in range(len(RAMP_ORDERS)):
            if np.isnan(fl[i, 0]):
                cells += '   .'
            elif np.all(np.isnan(o[i])):
                cells += '   ~'
            else:
                cells += f'{np.nanmin(o[i]):4.0f}'
        print(f'{w["t0_s"]:5.1f}-{w["t1_s"]:4.1f}  {w["rpm_min"]:4.0f}-{w["rpm_max"]:4.0f} |'
              + cells)
    print(f'   per order, the windows from {STARTUP_S:g} s on where fully controlled and '
          'measurable: median / lowest [dB] (rpm of the lowest)')
    for o in summ['orders']:
        if not o['windows_full_weight']:
            print(f'   h={o["order"]:2d}: never fully controlled')
            continue
        cells = []
        for k in range(2):
            if o['median_db'][k] is None:
                cells.append(f's{3 + k}  not measurable')
            else:
                cells.append(f's{3 + k} {o["median_db"][k]:5.1f} / {o["min_db"][k]:5.1f} '
                             f'({o["min_at_rpm"][k]:4.0f})')
        print(f'   h={o["order"]:2d} ({o["windows_full_weight"]:2d} windows, '
              f'{o["rpm_range"][0]:4.0f}-{o["rpm_range"][1]:4.0f} rpm; measurable '
              f'{o["windows_measurable"][0]}/{o["windows_measurable"][1]}): ' + ', '.join(cells))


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


def _order_labels(ax: Any, freqs: list[float], labels: list[str], colors: list[str]) -> None:
    """Order numbers just above the axes at their frequencies (small text)."""
    import matplotlib.transforms as mtransforms

    tr = mtransforms.blended_transform_factory(ax.transData, ax.transAxes)
    for f, lab, c in zip(freqs, labels, colors, strict=True):
        ax.text(f, 1.005, lab, transform=tr, ha='center', va='bottom', fontsize=8, color=c)


def _aliases(f_m: float, n_max: int) -> list[tuple[int, float]]:
    """(order, alias frequency) of the orders above fs/2, folded into 0 .. fs/2."""
    out = []
    for h in range(1, n_max + 1):
        f = h * f_m
        if f > FS / 2:
            out.append((h, abs(((f + FS / 2) % FS) - FS / 2)))
    return out


def fig_spectra(keep: dict[float, dict[str, Any]]) -> str:
    plt = _plt()
    fig, axes = plt.subplots(len(keep), 2, figsize=(15, 4.6 * len(keep) + 0.8), squeeze=False,
                             sharex=True)
    handles: dict[str, Any] = {}
    for row, (rpm, r) in enumerate(sorted(keep.items())):
        seg = r['segment']
        f_m = TEETH * rpm / 60.0
        cutoff = r['cutoff_hz']
        f, sd = spectra.amplitude_spectrum(r['d'], FS)
        _, se = spectra.amplitude_spectrum(r['e'], FS)
        n_ny = int((FS / 2) // f_m)
        alias = _aliases(f_m, 3 * int(FS // f_m))
        a_alias = spectra.line_amplitude(r['d'], [fa for _, fa in alias], FS)
        for k in range(2):
            ax = axes[row, k]
            ax.axvspan(FULL_HZ, cutoff, color='C0', alpha=0.10, lw=0, zorder=0)
            for h in range(1, n_ny + 1):
                ax.axvline(h * f_m, color='C0' if h * f_m < cutoff else '0.5', lw=0.6,
                           ls=':', zorder=0)
            dd = _db_amp(sd[:, k])
            handles['d'] = ax.fill_between(f, -140, dd, color='0.80', lw=0, zorder=1,
                                           label='uncontrolled d (twin, u = 0)')
            ax.plot(f, dd, color='0.45', lw=0.5, zorder=2)
            handles['e'], = ax.plot(f, _db_amp(se[:, k]), color='C3', lw=0.6, zorder=3,
                                    label='controlled e')
            handles['cut'] = ax.axvline(cutoff, color='C0', lw=1.3, ls='--', zorder=4,
                                        label=f'cut-off {cutoff / 1e3:g} kHz (orders below it '
                                        'in the reference)')
            handles['fade'] = ax.axvspan(0, 0, color='C0', alpha=0.10, lw=0,
                                         label=f'fade band {FULL_HZ / 1e3:g}-'
                                         f'{cutoff / 1e3:g} kHz (weight < 1)')
            strong = [(h, fa, a) for (h, fa), a in zip(alias, a_alias[:, k], strict=True)
                      if a > 10 ** (ALIAS_MARK_DB / 20) and fa > 50]
            if strong:
                handles['alias'], = ax.plot(
                    [fa for _, fa, _ in strong], [_db_amp(a) + 5 for *_, a in strong], 'v',
                    color='k', ms=5, mfc='none', ls='none', zorder=5,
                    label=f'alias of an order above fs/2 (in d > {ALIAS_MARK_DB:g} dB)')
            hs = list(range(1, n_ny + 1))
            _order_labels(ax, [h * f_m for h in hs], [str(h) for h in hs],
                          ['k' if h * f_m < cutoff else '0.5' for h in hs])
            att, lim = seg['overall_attenuation_db'][k], seg['limit_db'][k]
            ax.set_title(f'{rpm:g} rpm (f_m {f_m:.1f} Hz), sensor s{3 + k}: overall {att:.1f} dB '
                         f'(limit {lim:.1f} dB)', pad=14)
            ax.set_xlim(0, 5000)
            ax.set_ylim(-110, 15)
            ax.set_ylabel('amplitude [dB re 1 m/s²]')
            ax.grid(alpha=0.25, lw=0.5)
    for ax in axes[-1]:
        ax.set_xlabel('frequency [Hz]')
    fig.legend(handles=list(handles.values()), loc='lower center', ncol=3, fontsize=10,
               frameon=False)
    fig.suptitle(f'Acceleration spectra at the error sensors s3/s4, uncontrolled d vs '
                 f'controlled e: last {WINDOW_S:g} s (whole mesh periods) of {CONTROL_S:g} s of '
                 'control, seed 0\nHann window, single-sided amplitude; numbers above the '
                 'panels: mesh orders (grey: above the cut-off, not in the reference)',
                 fontsize=12)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    return _save(fig, 'gearbox-orders-spectra.png')


def fig_bars(keep: dict[float, dict[str, Any]]) -> str:
    plt = _plt()
    fig, axes = plt.subplots(len(keep), 2, figsize=(15, 4.4 * len(keep) + 0.8), squeeze=False)
    handles: dict[str, Any] = {}
    tabs = {}
    for rpm, r in keep.items():
        f_m = TEETH * rpm / 60.0
        hs = list(range(1, int((FS / 2) // f_m) + 1))
        tabs[rpm] = (hs, spectra.harmonic_table(r['e'], r['d'], FS, f_m, hs,
                                                window_s=len(r['e']) / FS))
    lowest = min(row.e_amplitude for _, tab in tabs.values() for rows in tab for row in rows)
    bottom = min(-110.0, 10.0 * np.floor((_db_amp(np.array(lowest)) - 5.0) / 10.0))
    for row, (rpm, r) in enumerate(sorted(keep.items())):
        seg = r['segment']
        f_m = TEETH * rpm / 60.0
        cutoff = r['cutoff_hz']
        weight = {o['order']: o['weight'] for o in seg['orders']}
        hs, tab = tabs[rpm]
        h = np.array(hs)
        ticks = [f'{x}' if weight.get(x, 0.0) >= 1.0 else
                 (f'{x}\n{weight[x]:.2f}' if x in weight else f'{x}\nn/c') for x in hs]
        for k in range(2):
            ax = axes[row, k]
            a_d = _db_amp(np.array([tab[i][k].d_amplitude for i in range(len(hs))]))
            a_e = _db_amp(np.array([tab[i][k].e_amplitude for i in range(len(hs))]))
            fl = _db_amp(np.array([tab[i][k].e_floor for i in range(len(hs))]))
            nc = [x for x in hs if x not in weight]
            fade = [x for x in hs if 0.0 < weight.get(x, 0.0) < 1.0]
            if fade:
                handles['fade'] = ax.axvspan(min(fade) - 0.5, max(fade) + 0.5, color='C0',
                                             alpha=0.10, lw=0,
                                             label='fade band (weight < 1, under the number)')
            if nc:
                handles['nc'] = ax.axvspan(min(nc) - 0.5, max(nc) + 0.5, color='0.5', alpha=0.15,
                                           lw=0, label='n/c: not in the reference (above the '
                                           f'{cutoff / 1e3:g} kHz cut-off)')
            handles['d'] = ax.bar(h - 0.2, a_d - bottom, 0.4, bottom=bottom, color='0.55',
                                  label='uncontrolled d')
            handles['e'] = ax.bar(h + 0.2, a_e - bottom, 0.4, bottom=bottom, color='C3',
                                  label='controlled e')
            handles['fl'], = ax.plot(h + 0.2, fl, '_', color='k', ms=11, mew=1.6, ls='none',
                                     label='noise floor of e (median of the nearby bins)')
            ax.set_xticks(h)
            ax.set_xticklabels(ticks, fontsize=9 if len(hs) > 15 else 10)
            ax.set_xlim(h[0] - 0.6, h[-1] + 0.6)
            ax.set_ylim(bottom, 12)
            ax.set(xlabel='mesh order h (line at h f_m)', ylabel='line amplitude [dB re 1 m/s²]')
            att = seg['overall_attenuation_db'][k]
            ax.set_title(f'{rpm:g} rpm (f_m {f_m:.1f} Hz), sensor s{3 + k}: overall {att:.1f} dB')
            ax.grid(axis='y', alpha=0.3, lw=0.5)
    fig.legend(handles=list(handles.values()), loc='lower center', ncol=3, fontsize=10,
               frameon=False)
    fig.suptitle(f'Mesh-order line amplitudes: Hann, last {WINDOW_S:g} s (whole mesh periods) of '
                 f'{CONTROL_S:g} s of control, seed 0; every order up to fs/2', fontsize=12)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    return _save(fig, 'gearbox-orders-bars.png')


def fig_ramp(ramp: dict[str, Any], limits: dict[float, list[float]]) -> str:
    plt = _plt()
    ws = ramp['windows']
    leg = ramp['leg_s']
    edges = np.r_[[w['t0_s'] for w in ws], ws[-1]['t1_s']]
    tc = 0.5 * (edges[:-1] + edges[1:])
    att = np.array([w['overall_db'] for w in ws])
    fig, axes = plt.subplots(4, 1, figsize=(13, 15),
                             gridspec_kw={'height_ratios': [0.8, 1.4, 1.1, 1.7]})
    fig.subplots_adjust(left=0.08, right=0.76, top=0.935, bottom=0.05, hspace=0.45)
    ax = axes[0]
    ax.plot(ramp['t_trace'], ramp['rpm_trace'], 'k', lw=1.4)
    ax.set(xlabel='time from the start of control [s]', ylabel='shaft speed [rpm]',
           xlim=(0, 2 * leg), title=f'Speed: {RAMP_LO:g} -> {RAMP_HI:g} rpm in {leg:g} s and '
           f'back ({(RAMP_HI - RAMP_LO) / leg:g} rpm/s)')
    ax.grid(alpha=0.3, lw=0.5)
    ax2 = ax.twinx()
    lo, hi = ax.get_ylim()
    ax2.set_ylim(lo * TEETH / 60, hi * TEETH / 60)
    ax2.set_ylabel('f_m [Hz]')
    ax = axes[1]
    for k in range(2):
        ax.stairs(att[:, k], edges, baseline=None, color=f'C{k}', lw=1.6,
                  label=f'sensor s{3 + k}')
    for lev in LEVELS_DB:
        ax.axhline(lev, color='k', ls='--', lw=0.9)
        ax.text(2 * leg - 0.1, lev + 0.3, f'{lev:g} dB', ha='right', va='bottom', fontsize=9)
    first = True
    for rpm, lim in sorted(limits.items()):
        frac = (rpm - RAMP_LO) / (RAMP_HI - RAMP_LO)
        if not 0.0 <= frac <= 1.0:
            continue
        ts = sorted({frac * leg, (2.0 - frac) * leg})
        for k in range(2):
            ax.plot(ts, [lim[k]] * len(ts), 'v^'[k], color=f'C{k}', mfc='none', ms=8, ls='none',
                    clip_on=False, label=(f'limit at constant speed, s{3 + k}' if first
                                          else None))
        first = False
    ax.set(xlabel='time from the start of control [s]', ylabel='overall attenuation [dB]',
           xlim=(0, 2 * leg), title=f'Overall attenuation of e against d, {RAMP_WINDOW_S:g} s '
           'windows (positive = reduced)')
    ax.set_ylim(min(-10.0, np.nanmin(att) - 1), max(25.0, np.nanmax(att) + 2))
    ax.legend(loc='upper left', bbox_to_anchor=(1.01, 1.0), fontsize=10)
    ax.grid(alpha=0.3, lw=0.5)
    ax = axes[2]
    keys = (('full_weight_orders', f'orders h f_m < {FULL_HZ / 1e3:g} kHz (weight 1)', 'C3'),
            ('fade_band_orders', 'orders in the fade band', 'C1'),
            ('uncontrolled_orders_and_aliases', 'orders not in the reference\n(and their '
             'aliases)', '0.5'),
            ('probe_response', 'probe response S v', 'C2'))
    shares = np.array([[100 * np.mean(w['p_e_share'][key]) for key, _, _ in keys] for w in ws])
    rest = np.clip(100 - shares.sum(axis=1), 0, None)
    layers = np.c_[shares, rest]
    tops = np.cumsum(layers, axis=1)
    for i, (lab, c) in enumerate(zip([lab for _, lab, _ in keys] + ['rest (noise, ...)'],
                                     [c for *_, c in keys] + ['0.88'], strict=True)):
        lo = tops[:, i - 1] if i else np.zeros(len(ws))
        ax.fill_between(edges, np.r_[lo, lo[-1]], np.r_[tops[:, i], tops[-1, i]], step='post',
                        color=c, lw=0, label=lab)
    ax.set(xlabel='time from the start of control [s]', ylabel='share of P_e [%]',
           xlim=(0, 2 * leg), ylim=(0, 100),
           title=f'Where the residual power is: P_e by component, mean of s3/s4, '
           f'{RAMP_WINDOW_S:g} s windows')
    ax.legend(loc='upper left', bbox_to_anchor=(1.01, 1.0), fontsize=10)
    ax.grid(alpha=0.3, lw=0.5)
    ax = axes[3]
    rpm_w = np.array([w['rpm_mean'] for w in ws])
    oatt = np.array([w['order_att_db'] for w in ws])  # (W, H, 2)
    t0 = edges[:-1]
    up = (tc <= leg) & (t0 >= STARTUP_S)
    down = tc > leg
    for c, h in enumerate(PLOT_ORDERS):
        i = RAMP_ORDERS.index(h)
        with warnings.catch_warnings():
            warnings.simplefilter('ignore', RuntimeWarning)  # all-NaN windows: not measurable
            worst = np.nanmin(oatt[:, i, :], axis=1)
        ax.plot(rpm_w[up], worst[up], 'o-', color=f'C{c}', ms=4, lw=1.2, label=f'h = {h}, up')
        ax.plot(rpm_w[down], worst[down], 's--', color=f'C{c}', ms=4, lw=1.0, mfc='none',
                label=f'h = {h}, down')
    ax.axhline(20.0, color='k', ls='--', lw=0.9)
    ax.text(RAMP_LO - 15, 20.3, '20 dB', ha='left', va='bottom', fontsize=9)
    ax.set(xlabel='shaft speed, window mean [rpm]', ylabel='order attenuation [dB]',
           xlim=(RAMP_LO - 20, RAMP_HI + 20),
           title=f'Per-order attenuation (lower of s3/s4), while h f_m < {FULL_HZ:g} Hz; '
           f'order tracker over {RAMP_WINDOW_S:g} s windows')
    ax.legend(loc='upper left', bbox_to_anchor=(1.01, 1.0), fontsize=10, ncol=1)
    ax.grid(alpha=0.3, lw=0.5)
    fig.suptitle(f'Run-up and run-down, every mesh order below {GEARBOX_CUTOFF_HZ / 1e3:g} kHz '
                 f'in the reference, seed {ramp["seed"]}', fontsize=13)
    return _save(fig, 'gearbox-orders-rampup.png')


def _save(fig: Any, name: str) -> str:
    import matplotlib.pyplot as plt

    IMG.mkdir(parents=True, exist_ok=True)
    path = IMG / name
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return str(path.relative_to(ROOT))


# --------------------------------------------------------------------------- main


def _git_state() -> dict[str, Any] | None:
    """The commit and the uncommitted files the figures were measured on (None without git)."""
    import subprocess

    try:
        head = subprocess.run(['git', 'rev-parse', 'HEAD'], cwd=ROOT, capture_output=True,
                              text=True, check=True).stdout.strip()
        dirty = subprocess.run(['git', 'status', '--porcelain', '--', 'src'], cwd=ROOT,
                               capture_output=True, text=True, check=True).stdout.splitlines()
    except (OSError, subprocess.CalledProcessError):
        return None
    return {'head': head, 'uncommitted_in_src': [line[3:] for line in dirty]}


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
    payload['git'] = _git_state()
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / 'gearbox_orders.json'
    path.write_text(json.dumps(payload, indent=1, default=float))
    print(f'wrote {path}')
    ok = all(not r['diverged_seeds'] for r in rows) and (ramp is None or not ramp['diverged'])
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
