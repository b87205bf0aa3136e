"""Fault injection (issue 7): the rig split over two hosts, the link between them cut mid-run.

Two network namespaces on this machine joined by a veth pair stand for two hosts: the rig host
(the hardware bridge with the loopback backend, the driver, the observer) and the controller
host (controller, identifier). Fast DDS over UDP only (a profile generated here: its shared-
memory transport would bypass the link, /dev/shm being common to both), discovery by multicast
over the subnet (ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET, a multicast route on the link; adding
the peer's address in ROS_STATIC_PEERS as well stopped the data flowing here). Once the loop is
controlled, the rig host's end of the link goes down for 1.5 s, then up again. Asserted on
what the bridge wrote: never a non-finite value, zero within the watchdog timeout + ramp +
3 frames of the cut, and after the restore the loop resumes (>= 20 dB again).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from avc_bringup.faults import link_cut, netns_available, safe_bound_s

ROOT = Path(__file__).resolve().parents[1]
WHY_NOT = netns_available()


@pytest.mark.skipif(bool(WHY_NOT), reason=f'network namespaces unavailable: {WHY_NOT}')
@pytest.mark.timeout(120)
def test_link_cut_between_rig_and_controller_hosts(ros_env, tmp_path, monkeypatch) -> None:
    monkeypatch.setenv('NUMBA_CACHE_DIR',
                       os.environ.get('NUMBA_CACHE_DIR', str(ROOT / '.numba_cache')))
    r = link_cut(tmp_path / 'run', int(ros_env['ROS_DOMAIN_ID']), suffix=str(os.getpid() % 1000))
    print('\nlink cut 1.5 s between the rig host and the controller host: ' + json.dumps(
        {k: v for k, v in r.items() if k != 'logs'}, default=str))
    assert r['nonfinite_frames'] == 0
    t = r['time_to_safe_s']
    assert t is not None and t <= safe_bound_s(), r
    assert r['peak_after_safe'] == 0.0, r
    assert r['recovered_s'] is not None and r['recovered_s'] <= 15.0, r
    assert r['final_attenuation_db'] >= 20.0, r
