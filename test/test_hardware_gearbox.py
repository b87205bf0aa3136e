"""The gearbox through the hardware bridge (loopback backend) against the lock-step graph.

``./avc launch gearbox --plant hardware --backend loopback`` runs the same controller,
identifier and driver against the bridge, free-running, with the drive of frame k acting during
frame k + 2 (600 samples at N = 300). The launcher adapts the controller and the identifier to
that delay from the backend's buffering (anc_controller.rig_delay); this test checks that the
result is the lock-step graph's: overall attenuation within 3 dB at s3 and s4, and every fully
weighted order (below the reference taper, h f_m <= cut-off - fade) within 3 dB, both counted
up to 30 dB (the acceptance asks >= 20 dB of an order; deeper lines approach the sensor noise,
where a few dB are the noise's own scatter between two runs: order 14 at 500 rpm gave 59 / 43 dB
in lock-step and 34 / 31 dB on the bridge after 2 s, 53 / 51 dB after 6 s).

Time bounds (a busy 2-core machine): each run is 2 s of pre-identification + 6.01 s of control
= 234 frames of 30 ms; lock-step runs at about 1-2.5 x real time (<= 7 s), the bridge at real
time after its 50-frame handshake (~8 s); with start-up (kernels loaded, discovery: up to ~15 s
on a loaded machine) each launch takes well under 50 s (110 s allowed), and the test's bound
is 300 s for both.
A host stall longer than the driver's watchdog timeout (0.2 s) trips the latched watchdog and
the drive is zero from then on (the launch exits 3: the driver faulted); a host late for more
than a tenth of the 30 ms frames leaves the drive held or zero there (measured on this VM when
it was slow: 60-168 of 234 missed, lock-step p99 round trip 19 ms against 11 ms). Either run
is no measurement of the loop: the test says so and repeats it once, and skips, saying why,
if the second is none either.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from avc_bringup import run_summary
from avc_bringup.presets import GEARBOX_CUTOFF_HZ, GEARBOX_FADE_HZ

DURATION = '6'  # s of control, as README gives it (rounded up to 6.01 s: whole frames)
CAP_DB = 30.0
NODES = ['plant', 'controller', 'identifier', 'driver']


def launch(tmp_path: Path, domain: str, tag: str, graph: str, duration: str,
           *extra: str) -> tuple[int, str, Path]:
    logs = tmp_path / tag
    cmd = [sys.executable, '-m', 'avc_bringup.cli', 'launch', graph, '--duration', duration,
           '--domain-id', domain, '--log-dir', str(logs), *extra]
    p = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                       timeout=110, start_new_session=True)
    return p.returncode, p.stdout, logs


FRAMES = 234  # 7.02 s of 300 samples
FIR_FRAMES = 300  # 3 s of 100 samples


def _no_measurement(rc: int, summary: run_summary.RunSummary, frames: int) -> str | None:
    """Why a bridge run is no measurement of the loop, or None. More missed drive frames than a
    tenth of the run (the host late for its frames) and the drive was held or zero in a tenth
    of it; a host stall past the driver's watchdog (0.2 s) zeroes it from then on."""
    driver = summary.nodes.get('driver', {}).get('values', {})
    if rc == run_summary.EXIT_ERRORS and str(driver.get('drive/state', '')).startswith('fault'):
        return f'the host stalled past the driver watchdog ({driver.get("drive/state")})'
    missed = summary.nodes.get('plant', {}).get('values', {}).get('missed_frames', 0)
    if missed > frames // 10:
        return f'{missed} of {frames} drive frames missed (the host was late)'
    return None


def measured(tmp_path: Path, domain: str, tag: str, graph: str, duration: str, frames: int,
             *extra: str) -> tuple[str, run_summary.RunSummary]:
    """Launch; once more if the run was no measurement of the loop; skip if twice."""
    for attempt in ('', '-again'):
        rc, out, logs = launch(tmp_path, domain, tag + attempt, graph, duration, *extra)
        summary = run_summary.read_summary(logs / 'summary', NODES, ['controller'])
        why = _no_measurement(rc, summary, frames)
        if why is None:
            break
        print(f'\n{tag}{attempt}: no measurement of the loop: {why}')
    else:
        pytest.skip(f'{tag}: twice no measurement of the loop ({why}): a machine too busy for '
                    'a free-running rig of its frames')
    assert rc == 0, out
    return out, summary


def gearbox(tmp_path: Path, domain: str, tag: str, *extra: str) -> run_summary.RunSummary:
    out, summary = measured(tmp_path, domain, tag, 'gearbox', DURATION, FRAMES, *extra)
    assert 'overall attenuation (last 0.5 s, sensors s3/s4)' in out, out
    assert '--duration 6 s rounded up to 6.01 s' in out, out
    return summary


@pytest.mark.timeout(300)
def test_the_gearbox_on_the_bridge_is_controlled_as_in_lock_step(ros_env, tmp_path) -> None:
    domain = ros_env['ROS_DOMAIN_ID']
    lock = gearbox(tmp_path, domain, 'lockstep')
    rig = gearbox(tmp_path, domain, 'bridge', '--plant', 'hardware', '--backend', 'loopback')
    print(f'\noverall s3/s4: lock-step {lock.overall_db}, bridge {rig.overall_db} dB')
    assert lock.overall_db is not None and rig.overall_db is not None
    for a, b in zip(lock.overall_db, rig.overall_db, strict=True):
        assert a >= 15.0 and abs(a - b) <= 3.0, (lock.overall_db, rig.overall_db)
    full = GEARBOX_CUTOFF_HZ - GEARBOX_FADE_HZ
    compared = 0
    for o_l, o_r in zip(lock.orders, rig.orders, strict=True):
        assert o_l['order'] == o_r['order']
        if o_l['f_hz'] > full:
            continue
        for a, b in zip(o_l['attenuation_db'], o_r['attenuation_db'], strict=True):
            assert abs(min(a, CAP_DB) - min(b, CAP_DB)) <= 3.0, (o_l, o_r)
        compared += 1
    assert compared >= 18, compared  # 500 rpm: orders 1-19 below 4500 Hz
    assert not rig.diverged and rig.counter('watchdog_resets') == 0


@pytest.mark.timeout(240)
def test_the_fir_benchmark_on_the_bridge_reaches_its_floor(ros_env, tmp_path) -> None:
    """README: ``./avc launch fir-benchmark --duration 3 --plant hardware --backend loopback``:
    the benchmark's own configuration (mu_w = 0.01, L_s = 32), adapted to the 2-frame delay by
    the launcher (mu_w x 0.31, s_hat_delay = 200), controls as in lock-step (about 243 dB over
    the last 0.5 s of this noise-free plant; 100 dB asked here: convergence, not the last bits
    of double precision). One launch of 3 s (about 15 s with start-up; 110 s allowed), again
    if it was no measurement of the loop (as above; seen once: 32 of 300 frames missed, 27.9 dB)."""
    out, summary = measured(tmp_path, ros_env['ROS_DOMAIN_ID'], 'fir', 'fir-benchmark', '3',
                            FIR_FRAMES, '--plant', 'hardware', '--backend', 'loopback')
    assert summary.overall_db is not None and min(summary.overall_db) >= 100.0, out
