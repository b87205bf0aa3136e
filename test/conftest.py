"""Isolation and clean-up of the whole-graph tests (processes started from their executables).

Every test gets (autouse):

* its own ROS_DOMAIN_ID (0-101), derived from the pid and claimed with a lock file in
  ``/tmp/avc-domain-locks`` so that parallel runs of this harness do not share one;
* ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a ROS_LOG_DIR under its tmp_path;
* a timeout (120 s unless the test sets ``@pytest.mark.timeout``);
* a final check that no child process of the test process remains and that no Fast DDS
  shared-memory file (``/dev/shm/fastrtps_*``, ``sem.fastrtps_*``) created during the test is left
  unused (both are cleaned up, then the test fails). A port file that no process holds
  (reference count 0: Fast DDS's own race when participants end cleanly together,
  avc_bringup.isolation.orphan_ports) is removed and reported, not failed: no process of the
  test leaked it (a killed one keeps its references).

Fixtures: ``ros`` (an rclpy context in the test process, with test nodes and ``spin_until``) and
``procs`` (start processes with per-process log files; stopped with SIGINT, SIGTERM, SIGKILL).
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from avc_bringup.isolation import (  # shared with avc_bringup.faults (fault benchmark)
    child_pids,
    claim_domain_id,
    clean_after_kill,
    fastdds_shm_clean,
    kill_tree,
    orphan_ports,
    remove_shm,
    shm_files,
    stale_shm,
)

DEFAULT_TIMEOUT_S = 120


#: The test files that start node processes (graphs, rigs, fault injection): marked
#: ``multiprocess``, what ``./avc test --stress N`` runs N times (avc_bringup.testing).
MULTIPROCESS_FILES = frozenset({
    'test_bags_ros.py', 'test_fault_netns.py', 'test_fault_restart.py', 'test_faults.py',
    'test_free_running_controller.py', 'test_graph_fir.py', 'test_graph_gearbox.py',
    'test_graph_isolation.py', 'test_graph_launcher.py', 'test_graph_nodes.py',
    'test_graph_plant.py', 'test_graph_recorder.py', 'test_hardware_loopback.py',
    'test_hardware_gearbox.py', 'test_hardware_portaudio.py'})


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Bound every test in time (pytest-timeout) unless it sets its own timeout; mark the
    tests of MULTIPROCESS_FILES ``multiprocess``."""
    for item in items:
        if item.get_closest_marker('timeout') is None:
            item.add_marker(pytest.mark.timeout(DEFAULT_TIMEOUT_S))
        if item.path.name in MULTIPROCESS_FILES:
            item.add_marker(pytest.mark.multiprocess)


def write_params(path: Path, values: dict | None = None, **more: object) -> Path:
    """Write a ROS 2 params file giving every node (``/**``) ``values`` and ``more`` (strings
    quoted)."""
    items = {**(values or {}), **more}.items()
    lines = ['/**:', '  ros__parameters:'] + [
        f'    {k}: {v!r}' if isinstance(v, str) else f'    {k}: {v}' for k, v in items]
    path.write_text('\n'.join(lines) + '\n')
    return path


@pytest.fixture(autouse=True)
def ros_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[dict[str, str]]:
    """Per-test ROS environment (domain, localhost, log dir) and the leftover checks."""
    domain, fd = claim_domain_id()
    env = {'ROS_DOMAIN_ID': str(domain), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
           'ROS_LOG_DIR': str(tmp_path / 'ros_log'), 'PYTHONUNBUFFERED': '1',
           'RCUTILS_COLORIZED_OUTPUT': '0'}
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    before = shm_files()
    try:
        yield env
        problems = []
        deadline = time.monotonic() + 5.0
        while child_pids() and time.monotonic() < deadline:
            time.sleep(0.05)
        left = child_pids()
        if left:
            kill_tree(left)
            problems.append(f'child processes left behind: {left}')
        stale = stale_shm(before)
        orphans = orphan_ports(stale)
        if orphans:  # Fast DDS's own clean-exit race (isolation.orphan_ports), not a leak
            print(f'\nremoved Fast DDS port files that no process holds: {remove_shm(orphans)}')
        if stale - orphans:
            problems.append('Fast DDS shared-memory files left behind (held by a process that '
                            f'ended without releasing them): {sorted(stale - orphans)}')
            clean_after_kill(before)
        assert not problems, '; '.join(problems)
    finally:
        kill_tree(child_pids())
        os.close(fd)


# -- rclpy in the test process ----------------------------------------------------------------
class Ros:
    """rclpy in the test process: test nodes on the default context and an EventsExecutor.

    The default context (initialised per test, after the per-test environment is set) is used
    on purpose: an EventsExecutor on a non-default ``rclpy.Context`` delivered no message at all
    in some runs here (SingleThreadedExecutor on the same context did); the nodes themselves run
    the EventsExecutor on the default context (avc_common.node_base.run_node).
    """

    def __init__(self) -> None:
        import rclpy
        from rclpy.experimental import EventsExecutor
        self.rclpy = rclpy
        rclpy.init()
        self.executor = EventsExecutor()
        self.nodes: list = []

    def node(self, name: str, **kwargs):
        """Create a test node (spun by :meth:`spin_until`).

        The node joins the executor at the next :meth:`spin_until`, after its subscriptions
        were made.
        """
        from rclpy.node import Node
        node = Node(name, **kwargs)
        self.nodes.append(node)
        return node

    def destroy(self, node) -> None:
        """Destroy a test node before the end of the test (its readers no longer match)."""
        if node in self.executor.get_nodes():
            self.executor.remove_node(node)
        self.nodes.remove(node)
        node.destroy_node()

    def spin_until(self, done: Callable[[], bool], timeout: float, what: str = '') -> float:
        """Spin until ``done()`` is true; return the wall time it took [s].

        :raises AssertionError: after ``timeout`` seconds, naming ``what``.
        """
        from avc_common.node_base import drain_subscriptions
        for node in self.nodes:
            if node not in self.executor.get_nodes():
                self.executor.add_node(node)
        t0 = time.monotonic()
        while not done():
            if time.monotonic() - t0 > timeout:
                raise AssertionError(f'timed out after {timeout} s waiting for {what or done}')
            self.executor.spin_once(timeout_sec=0.05)
            # the messages whose new-message event the EventsExecutor lost under load
            for node in self.nodes:
                drain_subscriptions(node.subscriptions)
        return time.monotonic() - t0

    def close(self) -> None:
        """Destroy the nodes and shut rclpy down."""
        for node in list(self.nodes):
            self.destroy(node)
        self.executor.shutdown()
        self.rclpy.try_shutdown()


@pytest.fixture
def ros(ros_env: dict[str, str]) -> Iterator[Ros]:
    """An rclpy context for test nodes (made after the per-test environment is set)."""
    r = Ros()
    try:
        yield r
    finally:
        r.close()


# -- processes --------------------------------------------------------------------------------
class Procs:
    """Processes started by a test, each with a log file; all stopped at teardown."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.started: dict[str, subprocess.Popen] = {}

    def start(self, name: str, cmd: list[str]) -> subprocess.Popen:
        """Start ``cmd`` with stdout+stderr to ``<tmp>/<name>.log``."""
        log = open(self.log_dir / f'{name}.log', 'w')  # noqa: SIM115 (kept open by the child)
        p = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                             start_new_session=True)
        log.close()
        self.started[name] = p
        return p

    def log(self, name: str) -> str:
        """The log text of a started process."""
        return (self.log_dir / f'{name}.log').read_text(errors='replace')

    def stop(self, name: str, timeout: float = 10.0) -> int:
        """SIGINT, then SIGTERM, then SIGKILL; return the exit status."""
        p = self.started[name]
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if p.poll() is not None:
                break
            p.send_signal(sig)
            try:
                p.wait(timeout / 2 if sig != signal.SIGKILL else timeout)
            except subprocess.TimeoutExpired:
                continue
        if p.poll() is None:
            p.wait(timeout)
        return p.returncode

    def stop_all(self) -> None:
        """Stop every process still running."""
        killed = False
        for name, p in self.started.items():
            if p.poll() is None:
                self.stop(name)
                killed = killed or p.returncode == -signal.SIGKILL
        if killed:
            fastdds_shm_clean()


@pytest.fixture
def procs(tmp_path: Path, ros_env: dict[str, str]) -> Iterator[Procs]:
    """Start processes with log files under tmp_path; all stopped at teardown."""
    p = Procs(tmp_path)
    try:
        yield p
    finally:
        p.stop_all()
