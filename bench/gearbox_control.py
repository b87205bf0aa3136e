"""Closed loop on the gearbox plant: uncontrolled vs controlled (the paper's Figs. 19-24).

The issue-4 configuration (avc_bringup.presets.gearbox_three_orders_config: 500 rpm, 5 N m,
sensor noise
0.002 m/s^2, tacho reference at 1-3 f_m, 2 actuators x 2 error sensors s3/s4) is run with the
methods 'modified' (the paper's Fig. 13), 'eriksson' (Fig. 12, the paper's "Lim's method";
constant probe) and 'fxlms-true-s' (S_hat = the linearised S, the reference result), plus
'modified-plain' (the paper as written: no Q control term, NLMS Q) for information. Each run is
2 s at 500 rpm then 2 s at 1000 rpm (speed step at 2 s of control). Outputs:

* attenuation table [dB] at f_m, 2 f_m, 3 f_m at s3 and s4 per method, over the last 0.5 s at
  500 rpm (before the step) and at 1000 rpm (end of the run) (avc_bringup.spectra convention),
  and the same for the support (housing) displacements S2R/S2B;
* re-convergence time after the step: first time after which every line stays above 20/30/20 dB
  in sliding 0.2 s windows (hop 0.05 s);
* figures in bench/out/: gearbox_fig19_mesh_force.png (mesh force vs time),
  gearbox_fig20_23_displacements.png (bearing inner rings and supports, y), gearbox_fig24_support_
  spectra.png (support displacement spectra, uncontrolled vs each method),
  gearbox_speed_step.png (s3 error and sliding attenuation through the step);
* the plant's real-time factor vs frame size (gear_plant_sim.gearbox.checks.real_time_factor)
  and the wall time of each closed-loop run;
* bench/out/gearbox_control.json with all of it.

    OPENBLAS_NUM_THREADS=1 ./avc python bench/gearbox_control.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time
from contextlib import contextmanager
from typing import Any

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import numpy as np

from avc_bringup import pipeline, spectra
from avc_bringup.presets import gearbox_three_orders_config, mesh_frequency_track
from gear_plant_sim.gearbox import GearboxPlant, checks

ROOT = pathlib.Path(__file__).resolve().parents[1]
OUT = ROOT / 'bench' / 'out'
FS = 10_000.0
STEP_S = 2.0
REQUIRED = (20.0, 30.0, 20.0)
EXTRAS = ('mesh_force', 'ring_disp', 'housing_disp')
#: (label, method, RunConfig overrides)
RUNS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ('modified', 'modified', {}),
    ('eriksson', 'eriksson', {}),
    ('eriksson (1 N^2, mu_w/4)', 'eriksson', {'probe_variance': 1.0, 'mu_w': 0.0045}),
    ('fxlms-true-s', 'fxlms-true-s', {}),
    ('modified-plain', 'modified-plain', {}),
)


class RecordingPlant:
    """Delegates to a plant and keeps the controlled plant's extras of every frame."""

    def __init__(self, plant: Any) -> None:
        self._plant = plant
        self.extras: dict[str, list[np.ndarray]] = {name: [] for name in EXTRAS}

    def __getattr__(self, name: str) -> Any:
        return getattr(self._plant, name)

    def step(self, u: np.ndarray) -> Any:
        frame = self._plant.step(u)
        for name in EXTRAS:
            self.extras[name].append(frame.extras[name])
        return frame

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.concatenate(v) if v else np.zeros((0, 1)) for k, v in self.extras.items()}


@contextmanager
def recording() -> Any:
    """Make pipeline.run build a RecordingPlant (the run loop itself is untouched)."""
    made: list[RecordingPlant] = []
    original = pipeline.make_run_plant

    def make(run: pipeline.RunConfig, **kw: Any) -> Any:
        rec = RecordingPlant(original(run, **kw))
        made.append(rec)
        return rec

    pipeline.make_run_plant = make
    try:
        yield made
    finally:
        pipeline.make_run_plant = original


def uncontrolled(seconds: float, preid_s: float = 0.0) -> dict[str, np.ndarray]:
    """The plant with u = 0 (same options as the preset), extras over ``seconds`` of control
    (the first ``preid_s`` seconds dropped, as the pipeline drops its pre-identification)."""
    cfg = gearbox_three_orders_config(method='fxlms-true-s')
    seed = cfg.seeds()[0]
    opts = {k: v for k, v in cfg.plant_options.items()}
    plant = GearboxPlant(fs=FS, seed=seed, **opts)
    n_pre, n = round(preid_s * FS), round(seconds * FS)
    out: dict[str, list[np.ndarray]] = {name: [] for name in EXTRAS}
    for a in range(0, n_pre + n, 1000):
        m = min(1000, n_pre + n - a)
        fr = plant.step(np.zeros((m, 2)))
        for name in EXTRAS:
            out[name].append(fr.extras[name])
    return {k: np.concatenate(v)[n_pre:] for k, v in out.items()}


def run_method(label: str, method: str, overrides: dict[str, Any],
               duration: float) -> dict[str, Any]:
    cfg = gearbox_three_orders_config(method=method, duration_s=duration,
                             speed_steps=((STEP_S, 1000.0),), **overrides)
    with recording() as made:
        t0 = time.perf_counter()
        res = pipeline.run(cfg, progress=False)
        wall = time.perf_counter() - t0
    ext = made[0].arrays()
    n_pre = cfg.preid_samples
    ext = {k: v[n_pre:n_pre + len(res.e)] for k, v in ext.items()}
    fmf = np.asarray(mesh_frequency_track(cfg, len(res.e)))
    step = round(STEP_S * FS)
    finite = bool(np.all(np.isfinite(res.w_norm)) and np.all(np.isfinite(res.e)))
    diverged = res.diverged or not finite or bool(np.max(np.abs(res.u)) >= 200.0 - 1e-9 and
                                                  np.std(res.e[-5000:]) > np.std(res.d[-5000:]))
    tab_500 = spectra.harmonic_table(res.e[:step], res.d[:step], FS, fmf[step - 1], window_s=0.5)
    tab_1000 = spectra.harmonic_table(res.e, res.d, FS, fmf[-1], window_s=0.5)
    times, att = spectra.attenuation_vs_time(res.e, res.d, FS, fmf, window_s=0.2, hop_s=0.05)
    # convergence: trailing 0.5 s windows (a 0.2 s window cannot show 20 dB at f_m, 500 rpm:
    # its noise floor is ~22 dB below the line); per harmonic, both sensors
    t5, a5 = spectra.attenuation_vs_time(res.e, res.d, FS, fmf, window_s=0.5, hop_s=0.05)
    pre = t5 <= STEP_S + 1e-9
    t_500 = [spectra.convergence_time(t5[pre], a5[pre][:, h:h + 1], REQUIRED[h:h + 1])
             for h in range(3)]
    t_step = [spectra.convergence_time(t5, a5[:, h:h + 1], REQUIRED[h:h + 1],
                                       start_s=STEP_S + 0.5) for h in range(3)]
    return {
        'label': label, 'method': method, 'config': cfg, 'result': res, 'extras': ext,
        'fm_track': fmf, 'wall_s': wall, 'finite': finite, 'diverged': diverged,
        'table_500': tab_500, 'table_1000': tab_1000, 'att_times': times, 'att': att,
        'converged_500_s': t_500,
        'reconverged_after_step_s': [None if t is None else round(t - STEP_S, 3)
                                     for t in t_step],
        'u_max': float(np.nanmax(np.abs(res.u))),
        'probe_rms_control': float(np.sqrt(np.mean(res.v ** 2))),
    }


def displacement_attenuation(ctl: np.ndarray, unc: np.ndarray, f_m: float,
                             end: int) -> np.ndarray:
    """(H, 2) attenuation of the support displacements S2R, S2B (housing y, columns 2, 3)."""
    return spectra.attenuation_db(ctl[:end, 2:4], unc[:end, 2:4], FS, f_m, (1, 2, 3), 0.5)


def plots(runs: list[dict[str, Any]], unc: dict[str, np.ndarray]) -> list[str]:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    files = []
    main = next(r for r in runs if r['method'] == 'modified')
    ext = main['extras']
    t = np.arange(len(ext['mesh_force'])) / FS
    step = int(STEP_S * FS)
    # Fig. 19: mesh force
    fig, ax = plt.subplots(2, 1, figsize=(9, 6))
    ax[0].plot(t[:step], unc['mesh_force'][:step, 0], lw=0.5, label='uncontrolled')
    ax[0].plot(t[:step], ext['mesh_force'][:step, 0], lw=0.5, label='controlled (modified)')
    ax[0].set(xlabel='t [s]', ylabel='F_m [N]', title='Mesh force, 500 rpm (paper Fig. 19)')
    ax[0].legend(loc='upper right')
    z = slice(step - 300, step)
    ax[1].plot(t[z], unc['mesh_force'][z, 0], label='uncontrolled')
    ax[1].plot(t[z], ext['mesh_force'][z, 0], label='controlled (modified)')
    ax[1].set(xlabel='t [s]', ylabel='F_m [N]', title='last 30 ms before the speed step')
    fig.tight_layout()
    files.append(_save(fig, 'gearbox_fig19_mesh_force.png'))
    # Figs. 20-23: inner rings and supports, y
    names = ('S1R', 'S1B', 'S2R', 'S2B')
    fig, axes = plt.subplots(4, 2, figsize=(11, 10), sharex=True)
    z = slice(step - 500, step)
    for i, nm in enumerate(names):
        for col, (key, what) in enumerate((('ring_disp', 'bearing inner ring'),
                                           ('housing_disp', 'bearing support'))):
            a = axes[i, col]
            a.plot(t[z], 1e9 * unc[key][z, i], label='uncontrolled')
            a.plot(t[z], 1e9 * ext[key][z, i], label='controlled (modified)')
            a.set(ylabel='y [nm]', title=f'{what} {nm}')
    axes[0, 0].legend(loc='upper right', fontsize=8)
    for a in axes[-1]:
        a.set_xlabel('t [s]')
    fig.suptitle('Displacements (y), 500 rpm, last 50 ms before the step (paper Figs. 20-23)')
    fig.tight_layout()
    files.append(_save(fig, 'gearbox_fig20_23_displacements.png'))
    # Fig. 24: support displacement spectra
    fig, axes = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    seg = spectra.steady_segment(step, FS, 28 * 500 / 60, 0.96)
    f, su = spectra.amplitude_spectrum(unc['housing_disp'][seg, 2:4], FS)
    for k, a in enumerate(axes):
        a.semilogy(f, 1e9 * su[:, k], 'k', lw=0.8, label='uncontrolled')
        for r in runs:
            if r['method'] == 'modified-plain' or not r['finite']:
                continue
            _, sc = spectra.amplitude_spectrum(r['extras']['housing_disp'][seg, 2:4], FS)
            a.semilogy(f, 1e9 * sc[:, k], lw=0.7, label=r['label'])
        a.set(xlim=(0, 2000), ylim=(1e-4, 30), ylabel='amplitude [nm]',
              title=f'support {names[2 + k]} (error sensor s{3 + k}) y displacement')
        for h in (1, 2, 3):
            a.axvline(h * 28 * 500 / 60, color='grey', lw=0.5, ls=':')
    axes[0].legend(fontsize=8)
    axes[1].set_xlabel('f [Hz]')
    fig.suptitle('Support displacement spectra, 500 rpm, 0.96 s before the step (paper Fig. 24)')
    fig.tight_layout()
    files.append(_save(fig, 'gearbox_fig24_support_spectra.png'))
    # speed step
    fig, axes = plt.subplots(3, 1, figsize=(10, 9))
    res = main['result']
    tt = np.arange(len(res.e)) / FS
    axes[0].plot(tt, res.d[:, 0], lw=0.3, label='uncontrolled d (s3)')
    axes[0].plot(tt, res.e[:, 0], lw=0.3, label='controlled e (s3), modified')
    axes[0].set(ylabel='a [m/s^2]', title='s3 acceleration, 500 -> 1000 rpm at 2 s')
    axes[0].legend(loc='upper left', fontsize=8)
    for r in runs:
        if r['method'] in ('modified', 'fxlms-true-s'):
            for h, ls in zip(range(3), ('-', '--', ':'), strict=False):
                axes[1].plot(r['att_times'], r['att'][:, h, 0], ls,
                             label=f'{r["label"]} {h + 1} f_m')
    axes[1].axvline(STEP_S, color='grey', lw=0.5)
    axes[1].set(ylabel='attenuation s3 [dB]', ylim=(-20, 80),
                title='sliding attenuation (0.2 s Hann windows)')
    axes[1].legend(fontsize=7, ncol=2)
    axes[2].plot(tt, res.u, lw=0.3)
    axes[2].set(xlabel='t [s]', ylabel='u [N]', title='actuator forces (modified)')
    fig.tight_layout()
    files.append(_save(fig, 'gearbox_speed_step.png'))
    return files


def _save(fig: Any, name: str) -> str:
    import matplotlib.pyplot as plt

    path = OUT / name
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path.relative_to(ROOT))


def _fmt(tab: list[list[spectra.HarmonicRow]]) -> list[float]:
    return [round(tab[h][k].attenuation_db, 1) for h in range(3) for k in range(2)]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='skip the RTF scan and the plots')
    args = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    duration = 2 * STEP_S
    runs = [run_method(label, m, ov, duration) for label, m, ov in RUNS]
    # u = 0 plants aligned with each run's control phase (the speed step is not applied: only
    # the 500 rpm part is compared)
    unc_by_pre = {pre: uncontrolled(STEP_S, pre) for pre in {r['config'].preid_s for r in runs}}
    main_run = next(r for r in runs if r['method'] == 'modified')
    step = int(STEP_S * FS)
    print('Attenuation [dB] of the error accelerations (e vs uncontrolled twin d), last 0.5 s')
    hdr = '  '.join(f'{h}f_m s{k}' for h in (1, 2, 3) for k in (3, 4))
    print(f'{"method":<26} {"rpm":>5}  {hdr}   conv (1f 2f 3f) [s]  wall  u_max  probe')
    rows = []
    for r in runs:
        for rpm, tab in ((500, r['table_500']), (1000, r['table_1000'])):
            vals = _fmt(tab)
            conv = r['converged_500_s'] if rpm == 500 else r['reconverged_after_step_s']
            cs = ' '.join('  -  ' if c is None else f'{c:5.2f}' for c in conv)
            flag = '' if r['finite'] and not r['diverged'] else '  DIVERGED'
            print(f'{r["label"]:<26} {rpm:>5}  ' + '  '.join(f'{v:7.1f}' for v in vals) +
                  f'  {cs} {r["wall_s"]:5.1f} {r["u_max"]:6.1f} {r["probe_rms_control"]:.1e}'
                  + flag)
        ctl_disp = r['extras']['housing_disp']
        # a diverged run stops early: no full 500 rpm segment to compare
        disp = (displacement_attenuation(ctl_disp, unc_by_pre[r['config'].preid_s]['housing_disp'],
                                         28 * 500 / 60, step)
                if len(ctl_disp) >= step else np.full((3, 2), np.nan))
        rows.append({
            'label': r['label'], 'method': r['method'], 'diverged': r['diverged'],
            'finite': r['finite'],
            'attenuation_500rpm': [[x.as_dict() for x in row] for row in r['table_500']],
            'attenuation_1000rpm': [[x.as_dict() for x in row] for row in r['table_1000']],
            'support_disp_attenuation_500rpm_db': disp.round(2).tolist(),
            'converged_500rpm_s': r['converged_500_s'],
            'reconverged_after_step_s': r['reconverged_after_step_s'],
            'wall_s': r['wall_s'], 'simulated_s': duration + r['config'].preid_s,
            'u_max_N': r['u_max'], 'probe_rms_control_N': r['probe_rms_control'],
            'broadband_rms_e_over_d_last_0p5s': (np.std(r['result'].e[-5000:], axis=0) /
                                                 np.std(r['result'].d[-5000:], axis=0)).tolist()
            if r['finite'] else None,
            'config': r['config'].to_dict(),
        })
    print('conv: end of the first trailing 0.5 s window from which the line stays >= 20/30/20 '
          'dB at s3 and s4 (hop 0.05 s); at 1000 rpm counted from the step (so >= 0.5 s)')
    print('\nSupport (housing) displacement attenuation at S2R/S2B, 500 rpm [dB] '
          '(f_m, 2f_m, 3f_m) x (S2R, S2B):')
    for row in rows:
        print(f'  {row["label"]:<26} {row["support_disp_attenuation_500rpm_db"]}')
    rtf_rows = []
    figures: list[str] = []
    if not args.quick:
        print('\nPlant RTF (u = 0, no twin, 0.5 s, R = 4) vs frame size:')
        for f in (10, 50, 100, 150, 300):
            med, _ = checks.real_time_factor(f, seconds=0.5, repeats=1)
            rtf_rows.append({'frame': f, 'rtf': med})
            print(f'  frame {f:>4}: RTF {med:5.1f}')
        figures = plots(runs, unc_by_pre[main_run['config'].preid_s])
        print('\nfigures:', ', '.join(figures))
    prior = OUT / 'gearbox_plant_rtf.json'
    payload = {
        'runs': rows, 'plant_rtf_vs_frame': rtf_rows,
        'plant_rtf_bench': json.loads(prior.read_text()) if prior.exists() else None,
        'closed_loop_rtf': {r['label']: (duration + r['config'].preid_s) / r['wall_s']
                            for r in runs},
        'figures': figures, 'required_db': REQUIRED, 'step_s': STEP_S,
        'loadavg': os.getloadavg(),
    }
    (OUT / 'gearbox_control.json').write_text(json.dumps(payload, indent=1, default=str))
    print(f'wrote {OUT / "gearbox_control.json"}')
    ok = all(not r['diverged'] and None not in r['reconverged_after_step_s']
             for r in runs if r['method'] in ('modified', 'fxlms-true-s'))
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
