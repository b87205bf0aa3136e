"""Run every acceptance check of the gearbox plant (EXPECTED_RESULTS.md A–F), slow ones included.

Prints a table [id, expected, measured, tol, pass] and writes bench/out/gearbox_checks.json.
The expected numbers are literal copies of EXPECTED_RESULTS.md (the project never reads
/work/shared at run time).

    OPENBLAS_NUM_THREADS=1 ./avc python bench/gearbox_checks.py          # or
    OPENBLAS_NUM_THREADS=1 PYTHONPATH=src/gear_plant_sim .venv/bin/python bench/gearbox_checks.py
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import sys
import time

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
ROOT = pathlib.Path(__file__).resolve().parents[1]
try:
    import gear_plant_sim.gearbox  # noqa: F401
except ImportError:
    sys.path.insert(0, str(ROOT / 'src' / 'gear_plant_sim'))

import numpy as np  # noqa: E402

from gear_plant_sim.gearbox import (  # noqa: E402
    GearboxParams,
    GearboxPlant,
    build_core,
    checks,
    fe,
)
from gear_plant_sim.gearbox import linear as lin  # noqa: E402

FS = 10000.0
RESULTS: list[dict] = []


def fmt(x) -> str:
    if isinstance(x, (list, tuple, np.ndarray)):
        return '[' + ', '.join(fmt(v) for v in x) + ']'
    if isinstance(x, (bool, np.bool_)):
        return str(bool(x))
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if isinstance(x, (float, np.floating)):
        return f'{float(x):.4g}'
    return str(x)


def record(cid: str, expected, measured, tol: str, ok: bool) -> None:
    RESULTS.append(
        {
            'id': cid,
            'expected': fmt(expected),
            'measured': fmt(measured),
            'tol': tol,
            'pass': bool(ok),
        }
    )


def rel_ok(m, e, tol) -> bool:
    return bool(
        np.all(
            np.abs(np.asarray(m, float) - np.asarray(e, float))
            <= tol * np.abs(np.asarray(e, float))
        )
    )


def checks_a(p: GearboxParams) -> None:
    rows = [
        ('A1', [p.r_b * 1e3, p.p_b * 1e3, p.Z_alpha * 1e3], [41.769, 9.3730, 15.353]),
        ('A2', [p.eps, p.double_fraction], [1.6380, 0.6380]),
        ('A3', [p.mesh_frequency(r) for r in (500, 1000, 5000)], [233.333, 466.667, 2333.33]),
        ('A4', [p.k_s, p.k_mean, p.k_d], [8.890e7, 1.3145e8, 1.5564e8]),
        (
            'A5',
            [p.m_g, p.I_pg, p.I_gear, p.m_e, p.c_m],
            [0.27179, 3.0115e-4, 5.0393e-4, 0.14443, 435.7],
        ),
        ('A6', [p.F_static, p.static_deflection * 1e6], [119.71, 0.911]),
        ('A7', [p.k_A, p.k_eq, p.current_gain], [7.601e7, 5.042e6, 30.3]),
        ('A8', [p.shaft_mass, p.I_p_shaft], [1.8821, 2.0278e-4]),
        ('A9', [p.first_contact_time * 1e3], [0.926]),
    ]
    for cid, m, e in rows:
        # ±0.1 %, or the rounding of the printed value (A7: 30.25 N/A printed as 30.3)
        ok = rel_ok(m, e, 1e-3) or (
            cid == 'A7' and rel_ok(m[:2], e[:2], 1e-3) and round(m[2], 1) == e[2]
        )
        record(cid, e, m, '±0.1 % (printed rounding)', ok)


def checks_b(core) -> None:
    fm, rm = core.fm, core.rm
    f1 = fe.pinned_shaft_frequencies(fm.p, 6)
    e1 = [644.5, 2640.7, 4743.8, 6539.2, 8656.9, 11287.3]
    record('B1', e1, f1, '±0.5 %', rel_ok(f1, e1, 5e-3))
    t3 = np.array([602.01, 2916.8, 4461.6, 6561.9, 8601.4, 12222.4])
    rms_log = float(np.sqrt(np.mean(np.log(f1 / t3) ** 2)))
    record(
        'B2 [P]',
        'each ≤ 10 %, rms log 6.4 %',
        [*(100 * (f1 / t3 - 1)), 100 * rms_log],
        '≤ 10 % each',
        bool(np.all(np.abs(f1 / t3 - 1) <= 0.1)),
    )
    f, Phi = fe.system_modes(fm)
    e3 = [470.8, 569.4, 569.4, 649.3, 831.6]
    ok = (
        rel_ok(f[:5], e3, 5e-3)
        and f[5:9].min() >= 1462.7 * 0.995
        and f[5:9].max() <= 1473.2 * 1.005
    )
    record('B3', [*e3, '1462.7–1473.2 ×4'], list(f[:9]), '±0.5 %', ok)
    share = fe.mesh_energy_share(fm, Phi)
    top = np.argsort(-share)[:2]
    m4 = [f[top[0]], share[top[0]], f[top[1]], share[top[1]]]
    ok = (
        rel_ok(m4[0], 6020, 0.01)
        and abs(m4[1] - 0.70) <= 0.01
        and rel_ok(m4[2], 4290, 0.01)
        and abs(m4[3] - 0.25) <= 0.01
    )
    record('B4', [6020, 0.70, 4290, 0.25], m4, '±1 %', ok)
    record('B5 [P]', 476.8, f[0], '±3 %', rel_ok(f[0], 476.8, 0.03))
    ff = np.linspace(50, 5000, 991)
    err = float(
        np.max(
            np.abs(lin.accel_frf_reduced(rm, ff) - lin.accel_frf_full(fm, ff))
            / np.abs(lin.accel_frf_full(fm, ff))
        )
    )
    record('B6', 4.95e-3, err, '< 1 %', err < 0.01)


def checks_c() -> float:
    plant, out = checks.steady_run(seconds=1.0)
    tail = {k: v[-9600:] for k, v in out.items()}
    fm_ = plant.mesh_frequency
    gap = float(np.mean(out['contact'] == 0) * 100)
    back = float(np.mean(out['contact'] == 2) * 100)
    record('C1', [0, 0], [gap, back], 'exact (%)', gap == 0 and back == 0)
    F = tail['mesh_force'][:, 0]
    m2 = [F.mean(), F.min(), F.max()]
    ok = rel_ok(m2[0], 119.87, 0.01) and abs(m2[1] - 61.78) <= 3 and abs(m2[2] - 209.45) <= 3
    record('C2', [119.87, 61.78, 209.45], m2, '±1 % / ±3 N / ±3 N', ok)
    m3, m4, ok3, ok4 = [], [], True, True
    for j, e in ((2, 8.64e-9), (3, 8.79e-9)):
        top = checks.top_lines(tail['housing_disp'][:, j], FS, 2)
        m3 += [top[0][0], top[0][1] * 1e9]
        m4.append(top[0][1] / top[1][1])
        ok3 &= abs(top[0][0] - 2 * fm_) < 1e-6 and rel_ok(top[0][1], e, 0.1)
        ok4 &= top[0][1] / top[1][1] >= 1.5
    record('C3 [P]', [466.67, 8.64, 466.67, 8.79], m3, 'bin exact; ±10 %', ok3)
    record('C4 [P]', [2.10, 2.57], m4, '≥ 1.5', ok4)
    m5, ok5 = [], True
    for j, e in ((0, 24.1e-9), (1, 24.6e-9)):
        top = checks.top_lines(tail['housing_disp'][:, j], FS, 2)
        m5 += [top[0][1] * 1e9, top[1][1] * 1e9]
        ok5 &= abs(top[0][0] - 2 * fm_) < 1e-6 and rel_ok(top[0][1], e, 0.1) and top[1][1] < 4e-9
    record('C5', [24.1, '<4', 24.6, '<4'], m5, '±10 %', ok5)
    e6 = np.array(
        [0.407, 8.641, 1.384, 0.670, 0.259, 0.288, 4.118, 1.630, 1.248, 1.261, 0.173, 3.642]
    )
    a6 = checks.harmonic_amplitudes(tail['housing_disp'][:, 2], FS, fm_, range(1, 13))[:, 0] * 1e9
    record(
        'C6',
        e6,
        a6,
        '±15 % (0.05 nm floor)',
        bool(np.all(np.abs(a6 - e6) <= np.maximum(0.15 * e6, 0.05))),
    )
    a7 = checks.harmonic_amplitudes(tail['sensors'][:, 2], FS, fm_, (2, 7, 12))[:, 0]
    record('C7', [0.0743, 0.434, 1.096], a7, '±15 %', rel_ok(a7, [0.0743, 0.434, 1.096], 0.15))
    rms = np.sqrt(np.mean(tail['sensors'] ** 2, axis=0))
    e8 = [1.027, 0.940, 1.012, 0.887]
    record('C8', e8, rms, '±10 %', rel_ok(rms, e8, 0.1))
    top9 = [checks.top_lines(tail['sensors'][:, j], FS, 1)[0][0] for j in range(4)]
    record('C9 [P]', [2800.0] * 4, top9, 'bin exact', all(abs(f - 12 * fm_) < 1e-6 for f in top9))
    off = 0
    for j in range(4):
        for f, _ in checks.top_lines(tail['sensors'][:, j], FS, 10):
            off += abs(f - round(f / fm_) * fm_) > 0.5
    record('C10 [P]', 'top-10 at n f_m', f'{40 - off}/40 at n f_m', 'exact bins', off == 0)
    return float(rms[2])


def _d1_run(frame: int, noise: float) -> dict[str, np.ndarray]:
    plant = GearboxPlant(noise_std=noise, seed=7, track_disturbance=True)
    t = np.arange(2000) / FS
    u = np.column_stack([20 * np.sin(2 * np.pi * 466.67 * t), 15 * np.cos(2 * np.pi * 311 * t)])
    return checks.run(plant, 2000, frame, u)


def checks_d() -> None:
    for noise in (0.0, 0.002):
        runs = {f: _d1_run(f, noise) for f in (1, 7, 100, 2000)}
        same = all(
            np.array_equal(runs[f][k], runs[2000][k]) for f in (1, 7, 100) for k in runs[2000]
        )
        record(
            f'D1 (noise {noise})',
            'bitwise identical',
            'identical' if same else 'DIFFER',
            'exact',
            same,
        )
    _, ref = checks.steady_run(seconds=0.2, R=32, n_tau=64, frame=2000)
    ref = ref['sensors']
    errs = {
        rn: checks.convergence_error(*rn, ref)
        for rn in ((1, 16), (2, 16), (4, 16), (8, 16), (4, 64), (1, 64), (4, 1))
    }
    e2 = [3.0e-2, 1.3e-2, 7.6e-3, 3.9e-3, 1.7e-3]
    m2 = [errs[k] for k in ((1, 16), (2, 16), (4, 16), (8, 16), (4, 64))]
    record('D2', e2, m2, 'R=4/16 < 1 %', errs[(4, 16)] < 0.01)
    record(
        'D3',
        [7.62e-3, 7.62e-3],
        [errs[(1, 64)], errs[(4, 16)]],
        'same to 3 digits',
        f'{errs[(1, 64)]:.3g}' == f'{errs[(4, 16)]:.3g}',
    )
    record('D4', 1.36e-1, errs[(4, 1)], '> 5 %', errs[(4, 1)] > 0.05)
    out = checks.run(GearboxPlant(from_static=False), 3000, 100)
    m = checks.startup_metrics(out, FS)
    m5 = [
        m['first_contact_ms'],
        m['contact_starts'],
        m['end_separation_ms'],
        m['peak_mesh_force'],
        m['peak_abs_a_s3'],
    ]
    ok = (
        abs(m5[0] - 1.0) <= 0.1
        and 8 <= m5[1] <= 12
        and m5[2] <= 6.0
        and 1080 * 0.95 <= m5[3] <= 1100 * 1.05
        and rel_ok(m5[4], 153, 0.05)
    )
    record('D5', [1.0, 10, 5.0, '1080–1100', 153], m5, '±0.1 ms; 8–12; ≤ 6 ms; ±5 %; ±5 %', ok)
    record(
        'D5 contact starts per sub-step (info)',
        '(10 on the sample grid)',
        m['contact_starts_substep'],
        'info',
        True,
    )
    out32 = checks.run(GearboxPlant(from_static=False, R=32, n_tau=64), 1000, 1000)
    m32 = checks.startup_metrics(out32, FS)
    record(
        'D5 R=32/n_tau=64: starts, peak force (info)',
        [11, 1079.9],
        [m32['contact_starts'], m32['peak_mesh_force']],
        'info',
        True,
    )
    rms = float(np.sqrt(np.mean(out['sensors'][2000:3000, 2] ** 2)))
    record('D6', 1.016, rms, '±2 %', rel_ok(rms, 1.016, 0.02))
    S = GearboxPlant().secondary_path(512)
    record('D9', 0.0, float(np.abs(S[:, :, 0]).max()), 'exact', bool(np.all(S[:, :, 0] == 0)))


def checks_d_rtf() -> None:
    rtf = {
        f: checks.real_time_factor(f, seconds=1.0 if f >= 10 else 0.2)[0]
        for f in (1, 10, 50, 100, 500)
    }
    record('D7 [P]', '6–12× (≥ 2×)', rtf[100], '≥ 2×', rtf[100] >= 2)
    record(
        'D8 [P]',
        [1.45, 5.2, 7.6, 8.3, 8.0],
        [rtf[f] for f in (1, 10, 50, 100, 500)],
        'frame ≥ 10: ≥ 3×',
        all(rtf[f] >= 3 for f in (10, 50, 100, 500)),
    )


def checks_e(plant: GearboxPlant) -> None:
    rm = plant.core.rm
    fm_ = plant.mesh_frequency
    h = lin.impulse_response(rm, FS, 4096)
    S = lin.frf_discrete(rm, FS, fm_ * np.arange(1, 7))
    m1 = [abs(S[1, 2, 0]), abs(S[1, 3, 0]), abs(S[1, 2, 1]), abs(S[1, 3, 1])]
    e1 = [5.03e-2, 4.33e-2, 4.30e-2, 5.16e-2]
    record('E1', e1, m1, '±5 %', rel_ok(m1, e1, 0.05))
    m2 = [abs(S[0, 2, 0]), abs(S[0, 3, 0])]
    record('E2', [5.24e-3, 2.42e-3], m2, '±5 %', rel_ok(m2, [5.24e-3, 2.42e-3], 0.05))
    first, peak, en, ok3, ok4 = [], [], [], True, True
    for k in (2, 3):
        for j in (0, 1):
            x = np.abs(h[k, j])
            first.append(int(np.argmax(x > 0.05 * x.max())))
            peak.append(int(np.argmax(x)))
            n = lin.energy_taps(h[k, j], (0.9, 0.99, 0.999))
            en.append(n)
            ok3 &= abs(first[-1] - 3) <= 1 and 6 <= peak[-1] <= 16
            ok4 &= (
                35 * 0.95 <= n[0] <= 37 * 1.05
                and 76 * 0.95 <= n[1] <= 79 * 1.05
                and 123 * 0.95 <= n[2] <= 128 * 1.05
            )
    record('E3', 'first 3 / peak 7–15', [first, peak], '±1 tap', ok3)
    record('E4', '35–37 / 76–79 / 123–128', en, '±5 %', ok4)
    cond = {}
    for L in (32, 64, 128, 256):
        Sh = lin.frf_fir(h[2:4, :, :L], fm_ * np.arange(1, 7), FS)
        cond[L] = [lin.fxlms_condition(Sh[i], S[i, 2:4]) for i in range(6)]
    record(
        'E5 [P]',
        [-0.59, 0.22, -0.58, 0.98, 0.57, 0.80],
        cond[32],
        'sign pattern',
        list(np.sign(cond[32])) == [-1, 1, -1, 1, 1, 1],
    )
    ok6 = (
        list(np.sign(cond[64])) == [1, -1, 1, 1, 1, 1]
        and min(np.round(cond[128], 2)) >= 0.92
        and min(cond[256]) > 0.99
    )
    record(
        'E6 [P]',
        '64: −0.04 at 2×; 128 ≥ 0.92; 256 ≈ 1',
        [cond[64], cond[128], cond[256]],
        'sign pattern',
        ok6,
    )
    fb = [abs(S[1, 0, 0]), abs(S[1, 1, 0]), abs(S[1, 0, 1]), abs(S[1, 1, 1])]
    record(
        'E7 [P]',
        '9.4e-2–9.7e-2',
        fb,
        '±10 %',
        min(fb) >= 0.094 * 0.9 and max(fb) <= 0.097 * 1.1 and min(fb) > max(m1),
    )
    f4 = fm_ * np.arange(1, 5)
    p = plant.params
    Ss = lin.frf_discrete(rm, FS, f4, k=p.k_s)[:, 2, 0]
    Sd = lin.frf_discrete(rm, FS, f4, k=p.k_d)[:, 2, 0]
    Sb = lin.frf_discrete(rm, FS, f4)[:, 2, 0]
    dmag = np.abs(np.abs(Sd) - np.abs(Ss)) / np.abs(Sb) * 100
    dph = np.abs(np.degrees(np.angle(Sd / Ss)))
    ok8 = (
        np.argmax(dmag) == 2
        and abs(dmag.max() - 4.4) <= 1
        and np.argmax(dph) == 1
        and abs(dph.max() - 3.8) <= 1
    )
    record('E8', ['4.4 % at 3×', '3.8° at 2×'], [list(dmag), list(dph)], '±1 % / ±1°', ok8)
    force = 0.0743 / m1[0]
    record('E9 [P]', 1.5, force, 'order of magnitude', 0.5 < force < 5)


VARIANTS = {
    'baseline': {},
    'bearings as printed (7.1e6 / 5.3e6)': {'k_R': 7.1e6, 'k_B': 5.3e6},
    'physical-stiff bearings (3e8 / 7e7)': {'k_R': 3e8, 'k_B': 7e7},
    'stiff actuator branch (k_eq 2.05e7)': {'k_c': 2.8e7},
    'no actuator stiffness': {'k_eq_override': 0.0},
}
F_EXPECTED = {
    'baseline': (
        '471, 569, 569, 649, 832',
        '466.7:24.1, 1633:3.9, 2800:3.7',
        '466.7:8.64, 1633:4.12, 2800:3.64',
        1.01,
    ),
    'bearings as printed (7.1e6 / 5.3e6)': (
        '302, 333, 333, 462, 587, …',
        '233.3:1.36, 466.7:1.03, 1167:0.99',
        '466.7:2.94, 700:1.07, 2333:0.90',
        0.15,
    ),
    'physical-stiff bearings (3e8 / 7e7)': (
        '485, 594, 594, 669, 840',
        '466.7:13.9, 4900:11.2, 1633:4.4',
        '4900:11.2, 466.7:5.7, 1633:4.4',
        3.44,
    ),
    'stiff actuator branch (k_eq 2.05e7)': (
        '483, 569, 569, 745, 1013',
        '466.7:15.5, 1633:3.9, 2800:3.6',
        '1633:4.8, 2800:3.6, 1867:1.9',
        1.01,
    ),
    'no actuator stiffness': (
        '445, 569, 569, 569, 808',
        '466.7:10.0, 1633:4.0, 2800:3.7',
        '466.7:10.0, 1633:4.0, 2800:3.7',
        1.04,
    ),
}


def checks_f() -> list[dict]:
    rows = []
    for name, kw in VARIANTS.items():
        p = dataclasses.replace(GearboxParams(), **kw)
        core = build_core(p, FS, 4, 16)
        f, _ = fe.system_modes(core.fm)
        _, out = checks.steady_run(params=p, seconds=1.0)
        tail = {k: v[-9600:] for k, v in out.items()}

        def lines(x: np.ndarray) -> str:
            return ', '.join(f'{fr:.1f}:{a * 1e9:.2f}' for fr, a in checks.top_lines(x, FS, 3))

        rms = float(np.sqrt(np.mean(tail['sensors'][:, 2] ** 2)))
        exp = F_EXPECTED[name]
        row = {
            'variant': name,
            'modes_expected': exp[0],
            'modes': ', '.join(f'{x:.0f}' for x in f[f < 1200]),
            'S1R_expected': exp[1],
            'S1R': lines(tail['housing_disp'][:, 0]),
            'S2R_expected': exp[2],
            'S2R': lines(tail['housing_disp'][:, 2]),
            's3_rms_expected': exp[3],
            's3_rms': rms,
            'separation_%': float(np.mean(tail['contact'] != 1) * 100),
        }
        rows.append(row)
        record(f'F {name} [P]', f'rms {exp[3]}', rms, 'info (±10 %)', rel_ok(rms, exp[3], 0.1))
    return rows


def main() -> int:
    t0 = time.perf_counter()
    p = GearboxParams()
    core = build_core(p, FS, 4, 16)
    checks_a(p)
    checks_b(core)
    checks_c()
    checks_d()
    checks_e(GearboxPlant())
    checks_d_rtf()
    frows = checks_f()
    w = [max(len(r[k]) for r in RESULTS) for k in ('id', 'expected', 'measured', 'tol')]
    w = [min(x, 60) for x in w]
    print(f'{"id":<{w[0]}}  {"expected":<{w[1]}}  {"measured":<{w[2]}}  {"tol":<{w[3]}}  pass')
    for r in RESULTS:
        print(
            f'{r["id"]:<{w[0]}}  {r["expected"]:<{w[1]}}  {r["measured"]:<{w[2]}}  '
            f'{r["tol"]:<{w[3]}}  {"PASS" if r["pass"] else "FAIL"}'
        )
    print('\nF. parameter variants (500 rpm, 1 s)')
    for r in frows:
        print(f'  {r["variant"]}: separation {r["separation_%"]:.1f} % of samples')
        print(f'    modes <1.2 kHz {r["modes"]}   (expected {r["modes_expected"]})')
        print(f'    S1R lines      {r["S1R"]}   (expected {r["S1R_expected"]})')
        print(f'    S2R lines      {r["S2R"]}   (expected {r["S2R_expected"]})')
        print(f'    s3 rms         {r["s3_rms"]:.3f}   (expected {r["s3_rms_expected"]})')
    n_fail = sum(not r['pass'] for r in RESULTS)
    wall = time.perf_counter() - t0
    print(f'\n{len(RESULTS) - n_fail}/{len(RESULTS)} pass, {wall:.1f} s')
    out = ROOT / 'bench' / 'out'
    out.mkdir(parents=True, exist_ok=True)
    (out / 'gearbox_checks.json').write_text(
        json.dumps(
            {
                'checks': RESULTS,
                'variants': frows,
                'wall_s': wall,
                'openblas_threads': os.environ.get('OPENBLAS_NUM_THREADS'),
            },
            indent=1,
        )
    )
    return 1 if n_fail else 0


if __name__ == '__main__':
    sys.exit(main())
