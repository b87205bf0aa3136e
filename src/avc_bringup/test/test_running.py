"""The registry of running launches (avc_bringup.running): what a second terminal attaches to."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from avc_bringup import running


def _entry(pid: int, graph: str = 'gearbox', domain: int = 7, started: float = 1.0):
    return running.RunningGraph(pid=pid, graph=graph, domain_id=domain, log_dir='/tmp/x',
                                namespace='', started=started)


def test_register_find_unregister(tmp_path) -> None:
    assert running.find(tmp_path) == []
    running.register(tmp_path, _entry(os.getpid()))
    assert running.find(tmp_path) == [_entry(os.getpid())]
    assert running.choose(tmp_path).domain_id == 7
    running.unregister(tmp_path)
    assert running.find(tmp_path) == []


def test_a_dead_launchers_entry_is_skipped_and_removed(tmp_path) -> None:
    dead = subprocess.run([sys.executable, '-c', 'import os; print(os.getpid())'],
                          capture_output=True, text=True, check=True)
    pid = int(dead.stdout)
    path = running.register(tmp_path, _entry(pid))
    assert running.find(tmp_path) == [] and not path.exists()


def test_choose_and_resolve(tmp_path) -> None:
    with pytest.raises(LookupError, match='no running graph'):
        running.choose(tmp_path)
    running.register(tmp_path, _entry(os.getpid(), 'gearbox', 7, 1.0))
    running.register(tmp_path, _entry(os.getppid(), 'fir-benchmark', 9, 2.0))
    with pytest.raises(LookupError, match=r'2 running graphs.*--domain-id'):
        running.choose(tmp_path)
    assert running.choose(tmp_path, 'fir-benchmark').domain_id == 9
    # an explicit domain wins, then the environment's, then the registry's
    assert running.resolve(tmp_path, 3, None, {}) == (3, '', None)
    assert running.resolve(tmp_path, None, None, {'ROS_DOMAIN_ID': '12'}) == (None, '', None)
    with pytest.raises(LookupError, match='2 running'):
        running.resolve(tmp_path, None, None, {})
    running.unregister(tmp_path, os.getppid())
    domain, _, found = running.resolve(tmp_path, None, None, {})
    assert domain == 7 and found is not None and found.graph == 'gearbox'
    with pytest.raises(LookupError, match=r'0\.\.101'):
        running.resolve(tmp_path, 200, None, {})
