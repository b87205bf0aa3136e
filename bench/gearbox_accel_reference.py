"""The paper's accelerometer references (sensors s1/s2) beside the tacho references.

The gearbox plant's ``reference='accel'`` option feeds the controller the housing accelerations
at s1/s2 (delayed one frame, SPEC §8) instead of the tacho cos/sin of every order. This bench
runs the project's gearbox configuration (avc_bringup.presets.gearbox_run_config, 500 rpm, 1 s
pre-identification, 2 s of control, seed 0) with each reference and W/Q filters of L taps, and
prints the overall attenuation at s3/s4 over the last 0.5 s (10 log10 P_d / P_e, positive =
reduced) beside the physical limit. With the accelerometer references the identification gate
is off: Q(z) cannot predict d from s1/s2 to the gate's 0.1 %, so W would never be released.

Why the accelerometer references fail here: s1/s2 sit on the same housing as s3/s4 and carry
the actuators' own response (the reference is contaminated by the control, SPEC §8), so W
adapts inside a feedback loop that the FxLMS gradient does not model.

    ./avc python bench/gearbox_accel_reference.py

Writes bench/out/gearbox_accel_reference.json. About 30 s.
"""

from __future__ import annotations

import json
import os
import pathlib
import time

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

from avc_bringup.gearbox_report import gearbox_report
from avc_bringup.pipeline import run
from avc_bringup.presets import gearbox_run_config

OUT = pathlib.Path(__file__).resolve().parent / 'out' / 'gearbox_accel_reference.json'
#: (label, reference, taps of W and Q, W step, mu_w)
CASES = (
    ('tacho, every order (the default)', 'tacho', 1, 'newton', 0.2),
    ('accel s1/s2, L = 16, Newton', 'accel', 16, 'newton', 0.2),
    ('accel s1/s2, L = 64, Newton', 'accel', 64, 'newton', 0.05),
    ('accel s1/s2, L = 64, Newton, mu_w / 5', 'accel', 64, 'newton', 0.01),
    ('accel s1/s2, L = 16, LMS', 'accel', 16, 'lms', 1e-3),
)


def one(reference: str, taps: int, w_step: str, mu_w: float) -> dict:
    kw: dict = {'duration_s': 2.0}
    if reference == 'accel':
        kw.update(plant_options={'reference': 'accel'}, taps_w=taps, taps_q=taps, mu_w=mu_w,
                  controller_options={'w_step': w_step, 'gate': False},
                  identifier_options={'gate': False, 'held_probe': False})
    cfg = gearbox_run_config(**kw)
    t0 = time.perf_counter()
    res = run(cfg, progress=False)
    rep = gearbox_report(cfg, res)
    seg = rep['segments'][-1]  # a diverged run has no figures: None
    return {'overall_attenuation_db': seg.get('overall_attenuation_db'),
            'limit_db': seg.get('limit_db'), 'max_drive_n': rep['max_drive_n'],
            'diverged': rep['diverged'], 'wall_s': time.perf_counter() - t0}


def main() -> None:
    rows = []
    print(f"{'case':40s} {'s3 [dB]':>8s} {'s4 [dB]':>8s} {'limit s3/s4':>12s} "
          f"{'max |u|':>8s}  diverged")
    for label, ref, taps, w_step, mu in CASES:
        r = one(ref, taps, w_step, mu)
        r.update(case=label, reference=ref, taps=taps, w_step=w_step, mu_w=mu)
        rows.append(r)
        a, lim = r['overall_attenuation_db'], r['limit_db']
        figs = (f'{a[0]:8.1f} {a[1]:8.1f} {lim[0]:5.1f}/{lim[1]:<6.1f}' if a is not None
                else f"{'-':>8s} {'-':>8s} {'-':>12s}")
        print(f"{label:40s} {figs} {r['max_drive_n']:6.1f} N  "
              f"{'DIVERGED' if r['diverged'] else 'no'}")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({'rpm': 500.0, 'cases': rows}, indent=1))
    print(f'wrote {OUT}')


if __name__ == '__main__':
    main()
