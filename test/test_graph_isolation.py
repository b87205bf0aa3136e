"""Graph runs are isolated (own ROS_DOMAIN_ID), leave nothing behind; free-running mode counts
missed frames with the full graph.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import time
from pathlib import Path

import pytest

from avc_bringup.isolation import SHM, port_references, shm_in_use
from avc_bringup.launcher import load_graph, start_graph

LOCK_DIR = Path('/tmp/avc-domain-locks')  # the same locks as conftest.claim_domain_id


def live_port_references() -> dict[str, int | None]:
    """The reference counts of the Fast DDS port files that live processes map now."""
    used = shm_in_use()
    return {n: port_references(SHM / n) for n in used
            if n.startswith('fastrtps_port') and n[13:].isdigit()}


@contextlib.contextmanager
def another_domain(taken: int):
    """Claim a second free domain id (lock file) for the duration of a test."""
    LOCK_DIR.mkdir(exist_ok=True)
    for i in range(1, 102):
        domain = (taken + 17 * i) % 102
        fd = os.open(LOCK_DIR / f'{domain}.lock', os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        try:
            yield domain
        finally:
            os.close(fd)
        return
    raise RuntimeError('no second free domain id')


def processes_with(text: str) -> list[int]:
    """pids whose command line contains ``text``."""
    out = []
    for cmdline in Path('/proc').glob('[0-9]*/cmdline'):
        with contextlib.suppress(OSError):
            if text in cmdline.read_bytes().replace(b'\0', b' ').decode(errors='replace'):
                out.append(int(cmdline.parent.name))
    return out


@pytest.mark.timeout(120)
def test_two_graphs_in_their_own_domains_do_not_see_each_other(ros, ros_env, tmp_path) -> None:
    mine = int(ros_env['ROS_DOMAIN_ID'])
    node = ros.node('watcher')
    with another_domain(mine) as other:
        assert other != mine
        a = start_graph('fir-benchmark', domain_id=mine, log_dir=tmp_path / 'a', duration=1.0,
                        sets=['*.match_timeout_s=60'])
        graph_b = load_graph('fir-benchmark')
        graph_b.namespace = '/other'  # so that b's nodes would be told apart if they were seen
        b = start_graph(graph_b, domain_id=other, log_dir=tmp_path / 'b', duration=1.0,
                        sets=['*.match_timeout_s=60'])
        seen: set[str] = set()
        live_ports: dict[str, int | None] = {}
        try:
            def both_done() -> bool:
                seen.update(ns.rstrip('/') + '/' + n
                            for n, ns in node.get_node_names_and_namespaces())
                if not live_ports and len(seen) >= 4 and a.poll() is None:
                    live_ports.update(live_port_references())
                return a.poll() is not None and b.poll() is not None

            ros.spin_until(both_done, 90, 'both graphs')
        finally:
            a.stop()
            b.stop()
        assert (a.result, b.result) == (0, 0), (a.reason, b.reason)
    logs = {f'{g}/{n}': (tmp_path / g / f'{n}.log').read_text()
            for g in 'ab' for n in ('plant', 'controller', 'identifier', 'driver')}
    for name, log in logs.items():
        assert 'refused a frame' not in log and 'Traceback' not in log, f'{name}:\n{log}'
    for g in 'ab':
        assert 'run complete: 100 frames' in logs[f'{g}/plant']
    # this domain saw its own nodes, never the other graph's
    assert {'/plant', '/controller', '/identifier', '/driver'} & seen, seen
    assert not [n for n in seen if n.startswith('/other')], seen
    # the layout isolation.orphan_ports reads (Fast DDS 2.14's PortNode): every port file a live
    # process holds reads as held (a count >= 1, its own port id)
    assert live_ports and all(n is not None and n >= 1 for n in live_ports.values()), live_ports
    # nothing is left behind: no node process, no child of the test
    for handle in (a, b):
        assert all(rc is not None for rc in handle.returncodes().values())
        assert not processes_with(str(handle.log_dir)), 'node processes left behind'


@pytest.mark.timeout(120)
def test_free_running_full_graph_counts_misses(ros, ros_env, tmp_path) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    node = ros.node('diag_watch')
    diags: list = []
    node.create_subscription(DiagnosticArray, '/diagnostics', diags.append, 50)
    handle = start_graph('fir-benchmark', domain_id=int(ros_env['ROS_DOMAIN_ID']),
                         log_dir=tmp_path / 'logs', duration=1.0,
                         sets=['plant.mode=free', '*.match_timeout_s=60'])
    t0 = time.monotonic()
    try:
        ros.spin_until(lambda: handle.poll() is not None, 90, 'the free-running graph')
    finally:
        handle.stop()
    wall = time.monotonic() - t0
    log = (tmp_path / 'logs' / 'plant.log').read_text()
    assert handle.result == 0, handle.reason + '\n' + log
    m = re.search(r'run complete: 100 frames of 100 samples \(1.0 s\), (\d+) missed; .*frame '
                  r'round trip p50 ([\d.]+) ms, p99 ([\d.]+) ms', log)
    assert m, log
    missed = int(m.group(1))
    assert 0 <= missed <= 100
    plant = [s for a in diags for s in a.status if s.name == '/plant']
    # (the plant's status is published once a second of wall time: at least at start-up)
    assert all('missed_frames' in {kv.key for kv in s.values} for s in plant)
    print(f'\nfree-running full graph, N = 100, 1 s: {missed} missed frames, round trip p50 '
          f'{m.group(2)} ms, p99 {m.group(3)} ms, wall {wall:.1f} s')
