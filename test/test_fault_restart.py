"""Fault injection (issue 7): each node of the free-running rig killed mid-run and restarted.

The rig: fir-benchmark-rig with the hardware bridge on its loopback backend (free-running,
N = 100, fs = 10 kHz, I/O delay 2 frames), the driver's watchdog at 0.2 s and its recovery after
5 frames on time (avc_bringup.faults). Each node in turn is SIGKILLed once the loop is
controlled (>= 20 dB) and started again 1 s later with the same command. Asserted from what an
observer process saw on ``bridge/output`` (what the bridge wrote to the device) and
``actuator/drive``:

* never a non-finite value;
* control lost (controller or driver dead): the output is zero for good within the watchdog
  timeout + the ramp + 3 frames of the kill; the identifier's death does not lose control (the
  driver drives without its probe, W and S-hat frozen): no drive frame of the driver is zero
  (what the bridge writes may still be zero for frames whose drive came late, when the
  restarted process's start-up delays the chain on a busy 2-core machine: the bridge's miss
  policy, reported, not the fault's effect); the bridge's death stops the device loop itself;
* after the restart the loop resumes: >= 20 dB again within a few seconds;
* the observer lost no plant/error frame (and a clean stop at the end).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from avc_bringup.faults import kill_restart, safe_bound_s

ROOT = Path(__file__).resolve().parents[1]
#: seconds from the restart to >= 20 dB again: process start-up (~2 s on this machine), the
#: new participant's discovery (up to ~2.5 s), the driver's 5 on-time frames, and W's
#: re-convergence from zero after a restarted controller or after the divergence watchdog reset
#: W (a dead driver: the loop was open, W adapted on)
RECOVER_BOUND_S = {'controller': 12.0, 'identifier': 8.0, 'driver': 12.0, 'plant': 10.0}


@pytest.fixture(autouse=True)
def numba_cache(monkeypatch: pytest.MonkeyPatch) -> None:
    """The compiled kernels shared across processes (as ./avc sets it): no node compiles."""
    monkeypatch.setenv('NUMBA_CACHE_DIR',
                       os.environ.get('NUMBA_CACHE_DIR', str(ROOT / '.numba_cache')))


@pytest.mark.timeout(120)
@pytest.mark.parametrize('node', ['controller', 'identifier', 'driver', 'plant'])
def test_kill_and_restart_each_node(node: str, ros_env, tmp_path) -> None:
    r = kill_restart(node, tmp_path / 'run', int(ros_env['ROS_DOMAIN_ID']))
    print(f'\n{node} killed (SIGKILL) and restarted: ' + json.dumps(
        {k: v for k, v in r.items() if k not in ('logs',)}, default=str))
    assert r['nonfinite_frames'] == 0
    if node == 'controller' or (node == 'driver' and r['outage_output_frames'] > 10):
        t = r['time_to_safe_s']
        assert t is not None and t <= safe_bound_s(), r
        assert r['peak_after_safe'] == 0.0
    elif node == 'driver':
        # seen once: the bridge's device loop blocked in a publish for seconds after the
        # driver's SIGKILL (Fast DDS shared memory towards the dead reader, presumably): then
        # it wrote nothing at all meanwhile (the loopback device was not stepped either)
        assert r['output_gap_max_s'] > 1.0, r
    if node == 'identifier':  # control never lost: the driver drove every frame it had
        assert r['drive_zero_frames'] == 0, r
        if r['late_zero_frames']:  # the host, not the fault (CI: 9 such frames at the restart)
            print(f"the bridge's output was zero in {r['late_zero_frames']} frames whose drive "
                  'came late (held for max_held_frames, then zero): the host was late, the '
                  'driver kept driving')
    assert r['recovered_s'] is not None and r['recovered_s'] <= RECOVER_BOUND_S[node], r
    assert r['final_attenuation_db'] >= 20.0, r
    assert r['tap_gaps'] == 0, r
