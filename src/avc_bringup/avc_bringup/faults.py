"""Fault injection on the free-running rig (issue 7): kill and restart a node, cut a network link.

Shared by test/test_fault_restart.py, test/test_fault_netns.py and bench/robustness.py
(``--multi-process``). The rig is the graph ``fir-benchmark-rig`` with the hardware bridge on
its loopback backend (free-running at N = 100, fs = 10 kHz, I/O delay 2 frames), run until
stopped, the bridge publishing what it writes to the device on ``bridge/output``.

The observer is a separate process (:func:`tap_main`, ``python -m avc_bringup.faults tap
FILE``): it subscribes ``plant/error``, ``plant/disturbance``, ``bridge/output`` and
``actuator/drive`` and writes one JSON line per frame (topic, first_sample, arrival time on
CLOCK_MONOTONIC, peak |x|, energy, all finite), flushed as it goes. A process of its own can run
inside a network namespace, and it is what the bridge waits for as its extra subscriber. The
caller (:class:`FaultRig`) reads the file while the run goes on, injects the fault, and
:func:`analyse` turns the lines into the fault's figures:

* ``nonfinite``: frames with a non-finite value on ``bridge/output`` or ``actuator/drive``;
* ``time_to_safe_s``: from the fault (the newest error frame then) to the first output frame
  from which every output frame is zero until the node is back, in the graph's time (frames
  of N / fs: the bridge is paced by its clock, this process may run late);
* ``uncontrolled_frames``: output frames from the fault up to the last zero one (held, zero or
  ramp: not driven by fresh control); 0 if the output never went to zero;
* ``drive_zero_frames``: frames of ``actuator/drive`` after the fault that are zero: the driver
  itself not driving (a fault, its ramp, disabled);
* ``late_zero_frames``: zero output frames after the fault whose drive frame was not zero (or
  never came): the bridge's miss policy (``max_held_frames`` late frames in a row held, then
  zero), i.e. the chain was late on the host, not control lost;
* ``recovered_s``: wall time from the restart (or link restore) to the first of 10
  consecutive frames (0.1 s) attenuated by >= 20 dB (d^2 / e^2 per frame);
* ``tap_gaps``: frames of ``plant/error`` the observer did not get (a clean stop loses none);
* ``output_gap_max_s``: the longest silence of ``bridge/output`` after the fault: the bridge's
  device loop blocked (seen once when the driver was SIGKILLed: a publish of the bridge stalled
  for seconds, presumably Fast DDS's shared-memory transport towards the dead reader).
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from avc_bringup.launcher import (
    HARDWARE_WATCHDOG_S,
    GraphHandle,
    apply_overrides,
    load_graph,
    start_graph,
)

RIG_GRAPH = 'fir-benchmark-rig'
N = 100
FS = 10_000.0
PERIOD_S = N / FS
#: The driver's ramp to zero (driver.yaml ramp_time_s).
RAMP_S = 0.05
#: driver.watchdog_recover_frames in the fault runs: the rig resumes by itself after 50 ms on
#: time. Short on purpose: until the fault clears the drive is zero while the controller adapts
#: W on that open loop (nothing tells it), which pushes W past its optimum.
RECOVER_FRAMES = 5
#: Attenuation that counts as "controlled again" [dB], over RECOVER_WINDOW frames.
RECOVER_DB = 20.0
RECOVER_WINDOW = 10
TOPICS = ('plant/error', 'plant/disturbance', 'bridge/output', 'actuator/drive')
#: The rig's parameters for fault runs: until stopped, bridge/output on, the observer waited
#: for (plant/error: the identifier and the tap; plant/disturbance: the tap).
RIG_SETS = ('plant.duration_s=0', 'plant.publish_output=true', 'plant.error_subscribers=2',
            'plant.disturbance_subscribers=1', f'driver.watchdog_recover_frames={RECOVER_FRAMES}',
            # discovery on this shared machine took ~30 s in a few runs: wait longer
            '*.match_timeout_s=60', 'plant.warmup_timeout_s=60')
NODES = ('controller', 'identifier', 'driver', 'plant')
#: Frames into the run before a fault: the driver's watchdog is armed after 100 drive frames
#: (driver.watchdog_arm_frames), which follow the bridge's 50 handshake frames.
ARMED_FRAMES = 180


# -- the observer process --------------------------------------------------------------------
def tap_main(path: str) -> int:
    """Observer: one JSON line per frame of :data:`TOPICS` to ``path`` until SIGINT/SIGTERM."""
    import numpy as np
    import rclpy

    from avc_common.frames import decode_frame
    from avc_common.node_base import drain_subscriptions
    from avc_common.qos import RECORDER
    from avc_interfaces.msg import SignalFrame

    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(1))
    rclpy.init(args=[], signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = rclpy.create_node('fault_tap')
    with open(path, 'w', buffering=1) as out:
        def sink(topic: str) -> Callable[[bytes], None]:
            def on(raw: bytes) -> None:
                f = decode_frame(raw, finite=False)
                x = np.asarray(f.data)
                finite = bool(np.isfinite(x).all())
                out.write(json.dumps({
                    'topic': topic, 'k': int(f.first_sample), 't': time.monotonic(),
                    'peak': float(np.max(np.abs(x))) if finite else None,
                    'energy': float(np.sum(x * x)) if finite else None,
                    'finite': finite}) + '\n')
            return on

        for topic in TOPICS:
            node.create_subscription(SignalFrame, topic, sink(topic), RECORDER, raw=True)
        out.write(json.dumps({'topic': 'tap', 'k': 0, 't': time.monotonic()}) + '\n')
        while not stop:
            if not drain_subscriptions(node.subscriptions):  # no executor: polled
                time.sleep(0.003)
        drain_subscriptions(node.subscriptions)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


@dataclass
class Row:
    """One observed frame."""

    topic: str
    k: int
    t: float
    peak: float | None
    energy: float | None
    finite: bool


class TapLog:
    """The observer's lines, read incrementally."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.rows: list[Row] = []
        self._offset = 0

    def read(self) -> list[Row]:
        """Read the new complete lines; return all rows."""
        if not self.path.exists():
            return self.rows
        with open(self.path) as f:
            f.seek(self._offset)
            for line in f:
                if not line.endswith('\n'):
                    break
                self._offset += len(line)
                d = json.loads(line)
                if d['topic'] != 'tap':
                    self.rows.append(Row(d['topic'], d['k'], d['t'], d.get('peak'),
                                         d.get('energy'), d.get('finite', True)))
        return self.rows

    def topic(self, name: str, since: float = -math.inf) -> list[Row]:
        """Rows of one topic in arrival order (after ``since``, monotonic seconds)."""
        return [r for r in self.read() if r.topic == name and r.t >= since]

    def started(self) -> bool:
        """Whether the observer is up (its first line is written)."""
        return self.path.exists() and self.path.stat().st_size > 0


def attenuation_db(errors: list[Row], dists: list[Row]) -> dict[int, float]:
    """Per frame (by first_sample, the newest numbering): 10 log10(d^2 / e^2)."""
    d = {r.k: r.energy for r in dists if r.energy is not None}
    out = {}
    for r in errors:
        if r.energy is not None and r.k in d:
            out[r.k] = 10.0 * math.log10(max(d[r.k], 1e-300) / max(r.energy, 1e-300))
    return out


# -- the rig --------------------------------------------------------------------------------
@dataclass
class FaultRig:
    """The loopback rig and its observer, with the fault actions.

    :param log_dir: node logs and the observer's file.
    :param domain: ROS_DOMAIN_ID of the run.
    :param sets: more ``node.param=value`` overrides.
    :param env: extra environment of every process (e.g. the Fast DDS profile).
    :param prefixes: node name (or 'tap') -> command prefix (network namespaces).
    """

    log_dir: Path
    domain: int
    sets: Sequence[str] = ()
    env: Mapping[str, str] = field(default_factory=dict)
    prefixes: Mapping[str, Sequence[str]] = field(default_factory=dict)
    handle: GraphHandle | None = None
    tap: subprocess.Popen | None = None
    log: TapLog | None = None
    events: dict[str, float] = field(default_factory=dict)

    def start(self) -> None:
        """Start the observer, then the graph (the bridge waits for the observer)."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.log = TapLog(self.log_dir / 'tap.jsonl')
        if 'FASTRTPS_DEFAULT_PROFILES_FILE' not in self.env:
            self.env = {**self.env, **udp_only_env(self.log_dir)}
        env = dict(os.environ)
        env.update({'ROS_DOMAIN_ID': str(self.domain), 'PYTHONUNBUFFERED': '1',
                    'ROS_LOG_DIR': str(self.log_dir / 'ros')})
        env.update(self.env)
        with open(self.log_dir / 'tap.log', 'w') as out:
            self.tap = subprocess.Popen(
                [*self.prefixes.get('tap', []), sys.executable, '-m', 'avc_bringup.faults',
                 'tap', str(self.log.path)], stdin=subprocess.DEVNULL, stdout=out,
                stderr=subprocess.STDOUT, env=env, start_new_session=True)
        graph = load_graph(RIG_GRAPH)
        apply_overrides(graph, [*RIG_SETS, *self.sets], plant='hardware', backend='loopback')
        numba = os.environ.get('NUMBA_CACHE_DIR')
        extra = dict(self.env, **({'NUMBA_CACHE_DIR': numba} if numba else {}))
        self.handle = start_graph(graph, self.domain, self.log_dir, env=extra,
                                  prefixes={k: v for k, v in self.prefixes.items()
                                            if k != 'tap'})

    def wait(self, done: Callable[[], bool], timeout: float, what: str) -> float:
        """Wait until ``done()``; fail (naming ``what`` and a dead node) after ``timeout``."""
        t0 = time.monotonic()
        while not done():
            dead = {n: p.returncode for n, p in self.handle.processes.items()
                    if p.returncode is not None and n not in self.events.get('_down', ())}
            if dead:
                raise AssertionError(f'{what}: node(s) ended {dead}; logs in {self.log_dir}')
            if time.monotonic() - t0 > timeout:
                raise AssertionError(f'timed out after {timeout} s waiting for {what} (logs in '
                                     f'{self.log_dir})')
            time.sleep(0.02)
        return time.monotonic() - t0

    def controlled(self, since: float, frames: int = RECOVER_WINDOW) -> bool:
        """Whether the last ``frames`` frames since ``since`` are attenuated >= RECOVER_DB."""
        att = attenuation_db(self.log.topic('plant/error', since),
                             self.log.topic('plant/disturbance', since))
        errs = [r.k for r in self.log.topic('plant/error', since)][-frames:]
        return len(errs) == frames and all(att.get(k, -math.inf) >= RECOVER_DB for k in errs)

    def converge(self, timeout: float = 70.0, min_frames: int = ARMED_FRAMES) -> float:
        """Wait for the loop to be controlled (start-up, handshake, convergence) and at least
        ``min_frames`` frames into the run (the driver's watchdog is armed)."""
        def done() -> bool:
            errs = self.log.topic('plant/error')
            return (bool(errs) and errs[-1].k >= min_frames * N
                    and self.controlled(-math.inf, 2 * RECOVER_WINDOW))

        return self.wait(done, timeout, 'the rig to converge (>= 20 dB)')

    def mark(self, name: str) -> float:
        """Record the time of an event (monotonic)."""
        self.events[name] = time.monotonic()
        return self.events[name]

    def kill(self, node: str, sig: int = signal.SIGKILL) -> float:
        """Kill one node (SIGKILL: a crash); return the time."""
        p = self.handle.processes[node].popen
        self.events['_down'] = (*self.events.get('_down', ()), node)
        p.send_signal(sig)
        t = self.mark('fault')
        p.wait(10)
        self._killed = getattr(self, '_killed', False) or sig == signal.SIGKILL
        return t

    def restart(self, node: str) -> float:
        """Start the killed node again with the same command; return the time."""
        self.handle.restart(node)
        self.events['_down'] = tuple(n for n in self.events.get('_down', ()) if n != node)
        return self.mark('restore')

    def stop(self, before_shm: set[str] | None = None) -> None:
        """Stop the graph cleanly (SIGINT), then the observer; clean up after kills."""
        from avc_bringup.isolation import clean_after_kill
        if self.handle is not None:
            self.handle.stop()
        if self.tap is not None and self.tap.poll() is None:
            self.tap.send_signal(signal.SIGINT)
            try:
                self.tap.wait(10)
            except subprocess.TimeoutExpired:
                self.tap.kill()
                self.tap.wait(5)
        if before_shm is not None and (getattr(self, '_killed', False)
                                       or (self.handle is not None and self.handle.killed)):
            clean_after_kill(before_shm)


def analyse(log: TapLog, t_fault: float, t_restore: float, t_end: float) -> dict[str, Any]:
    """The fault's figures (module docstring) from the observer's rows."""
    rows = log.read()
    out_rows = [r for r in rows if r.topic == 'bridge/output']
    nonfinite = sum(1 for r in rows if r.topic in ('bridge/output', 'actuator/drive')
                    and not r.finite)
    errs_before = [r for r in rows if r.topic == 'plant/error' and r.t <= t_fault]
    k_fault = errs_before[-1].k if errs_before else None
    # output frames of the outage: arrived after the fault, before the node was back
    outage = [r for r in out_rows if t_fault < r.t <= t_restore]
    safe_from = None
    for i in range(len(outage)):
        if all(r.peak == 0.0 for r in outage[i:]):
            safe_from = outage[i]
            break
    time_to_safe = (None if safe_from is None or k_fault is None or safe_from.k < k_fault
                    else (safe_from.k - k_fault) / FS)
    peak_after_safe = max((r.peak or 0.0 for r in outage[outage.index(safe_from) + 1:]),
                          default=0.0) if safe_from else None
    # first controlled frame after the restore: non-zero output, then >= 20 dB
    att = attenuation_db([r for r in rows if r.topic == 'plant/error' and r.t > t_restore],
                         [r for r in rows if r.topic == 'plant/disturbance' and r.t > t_restore])
    errs_after = [r for r in rows if r.topic == 'plant/error' and r.t > t_restore]
    recovered = None
    for i in range(len(errs_after) - RECOVER_WINDOW + 1):
        win = errs_after[i:i + RECOVER_WINDOW]
        if all(att.get(r.k, -math.inf) >= RECOVER_DB for r in win):
            recovered = win[0].t - t_restore
            break
    # control resumed at the output frame after the last zero one (none: never at zero)
    after = [r for r in out_rows if r.t > t_fault]
    zeros = [i for i, r in enumerate(after) if r.peak == 0.0]
    uncontrolled = zeros[-1] + 1 if zeros else 0
    # what the driver itself sent after the fault: a zero frame is the driver not driving
    # (a fault, the ramp, disabled); a zero output frame whose drive frame was not zero is
    # the bridge's miss policy (the drive came late: held, then zero)
    drives = {r.k: r.peak for r in rows if r.topic == 'actuator/drive' and r.t > t_fault}
    drive_zero = sum(1 for p in drives.values() if p == 0.0)
    late_zero = sum(1 for r in after if r.peak == 0.0 and drives.get(r.k) != 0.0)
    final = [att[r.k] for r in errs_after[-RECOVER_WINDOW:] if r.k in att]
    # the longest silence of bridge/output after the fault (a stalled device loop)
    times = [r.t for r in out_rows if r.t > t_fault - PERIOD_S]
    gap = max((b - a for a, b in itertools.pairwise(times)), default=0.0)
    return {'k_fault': k_fault, 'nonfinite_frames': nonfinite, 'time_to_safe_s': time_to_safe,
            'peak_after_safe': peak_after_safe, 'outage_output_frames': len(outage),
            'uncontrolled_frames': uncontrolled, 'drive_zero_frames': drive_zero,
            'late_zero_frames': late_zero, 'recovered_s': recovered,
            'final_attenuation_db': min(final) if final else None,
            'tap_gaps': tap_gaps(rows, 'plant/error'),
            'max_output_during_outage': max((r.peak or 0.0 for r in outage), default=0.0),
            'output_gap_max_s': gap}


def tap_gaps(rows: list[Row], topic: str) -> int:
    """Frames of ``topic`` missing between consecutive ones (a restart resets the count)."""
    ks = [r.k for r in rows if r.topic == topic]
    return sum((b - a) // N - 1 for a, b in itertools.pairwise(ks) if b > a + N)


# -- scenarios ---------------------------------------------------------------------------
def kill_restart(node: str, log_dir: Path, domain: int, down_s: float = 1.0,
                 recover_timeout: float = 20.0, sig: int = signal.SIGKILL) -> dict[str, Any]:
    """Converge, kill ``node``, restart it ``down_s`` later, wait for recovery; the figures."""
    from avc_bringup.isolation import shm_files
    before = shm_files()
    rig = FaultRig(log_dir, domain)
    try:
        rig.start()
        rig.converge()
        time.sleep(0.3)
        t_fault = rig.kill(node, sig)
        time.sleep(down_s)
        t_restore = rig.restart(node)
        with contextlib.suppress(AssertionError):
            rig.wait(lambda: rig.controlled(t_restore), recover_timeout, 'recovery')
        time.sleep(0.5)
        t_end = time.monotonic()
    finally:
        rig.stop(before)
    res = analyse(rig.log, t_fault, t_restore, t_end)
    res.update(node=node, signal=signal.Signals(sig).name, down_s=down_s,
               logs=str(log_dir), diagnostics=node_diagnostics(log_dir))
    return res


def node_diagnostics(log_dir: Path) -> dict[str, list[str]]:
    """The resync / recovery lines of each node's log (for the report)."""
    keys = ('resync', 'fault cleared', 'watchdog:', 'no probe')
    out = {}
    for p in sorted(log_dir.glob('*.log')):
        lines = [line.strip()[:200] for line in p.read_text(errors='replace').splitlines()
                 if any(k in line for k in keys)]
        if lines:
            out[p.stem] = lines[:6]
    return out


# -- two hosts: network namespaces -----------------------------------------------------
NETNS_RIG, NETNS_CTRL = 'avc7rig', 'avc7ctl'
VETH_RIG, VETH_CTRL = 'avc7a', 'avc7b'
ADDR_RIG, ADDR_CTRL = '10.23.0.1', '10.23.0.2'

UDP_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>udp_only</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="udp_only_participant" is_default_profile="true">
    <rtps>
      <userTransports><transport_id>udp_only</transport_id></userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
  <data_writer profile_name="avc_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
"""


def udp_only_env(directory: Path) -> dict[str, str]:
    """Fast DDS over UDP only (a profile written to ``directory``). Used by every fault rig:
    with the shared-memory transport a SIGKILLed participant left files that stalled the others
    (a publish towards the dead reader blocked the bridge's device loop for 2.8 s once, and new
    participants took 30-60 s to start in two later runs); across network namespaces it would
    also bypass the link. The writers' heartbeat period is 0.1 s (Fast DDS: 3 s): samples lost
    on a cut link are only repaired after the writer's next heartbeat, and a reliable reader
    delivers nothing past the hole meanwhile (the link-cut recovery took 0.6-7 s, once more than
    20 s, with the default)."""
    profile = directory / 'fastdds_udp.xml'
    profile.write_text(UDP_PROFILE)
    return {'FASTRTPS_DEFAULT_PROFILES_FILE': str(profile),
            'FASTDDS_DEFAULT_PROFILES_FILE': str(profile)}


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(['ip', *args], capture_output=True, text=True, timeout=10,
                          check=check)


def netns_available() -> str:
    """'' if network namespaces can be made here, else the reason."""
    if os.geteuid() != 0:
        return 'not root (ip netns needs CAP_NET_ADMIN)'
    probe = 'avc7probe'
    r = _ip('netns', 'add', probe, check=False)
    if r.returncode:
        return f'ip netns add failed: {r.stderr.strip()}'
    _ip('netns', 'del', probe, check=False)
    return ''


@contextlib.contextmanager
def two_hosts(suffix: str = '') -> Iterator[tuple[str, str]]:
    """Two network namespaces joined by a veth pair (the rig host, the controller host);
    removed on exit. Yields their names."""
    rig, ctl = NETNS_RIG + suffix, NETNS_CTRL + suffix
    va, vb = VETH_RIG + suffix, VETH_CTRL + suffix
    for ns in (rig, ctl):
        _ip('netns', 'del', ns, check=False)
    try:
        _ip('netns', 'add', rig)
        _ip('netns', 'add', ctl)
        _ip('link', 'add', va, 'type', 'veth', 'peer', 'name', vb)
        _ip('link', 'set', va, 'netns', rig)
        _ip('link', 'set', vb, 'netns', ctl)
        for ns, dev, addr in ((rig, va, ADDR_RIG), (ctl, vb, ADDR_CTRL)):
            _ip('-n', ns, 'addr', 'add', f'{addr}/24', 'dev', dev)
            _ip('-n', ns, 'link', 'set', dev, 'up')
            _ip('-n', ns, 'link', 'set', 'lo', 'up')
            # SUBNET discovery multicasts (239.255.0.1): a route for it over the link
            _ip('-n', ns, 'route', 'add', '224.0.0.0/4', 'dev', dev)
        yield rig, ctl
    finally:
        for ns in (rig, ctl):  # deleting a namespace deletes its end of the veth pair
            _ip('netns', 'del', ns, check=False)
        _ip('link', 'del', va, check=False)


def link_cut(log_dir: Path, domain: int, cut_s: float = 1.5, recover_timeout: float = 20.0,
             suffix: str = '') -> dict[str, Any]:
    """The rig host (bridge + driver + observer) and the controller host (controller +
    identifier) in two namespaces over a veth pair, UDP only; converge, cut the link for
    ``cut_s``, restore it; the figures."""
    log_dir.mkdir(parents=True, exist_ok=True)
    env = {**udp_only_env(log_dir), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}
    with two_hosts(suffix) as (rig_ns, ctl_ns):
        pre = {name: ['ip', 'netns', 'exec', ns] for name, ns in (
            ('plant', rig_ns), ('driver', rig_ns), ('tap', rig_ns),
            ('controller', ctl_ns), ('identifier', ctl_ns))}
        rig = FaultRig(log_dir, domain, env=env, prefixes=pre)
        dev = VETH_RIG + suffix
        try:
            rig.start()
            rig.converge()
            time.sleep(0.3)
            _ip('-n', rig_ns, 'link', 'set', dev, 'down')
            t_fault = rig.mark('fault')
            time.sleep(cut_s)
            _ip('-n', rig_ns, 'link', 'set', dev, 'up')
            t_restore = rig.mark('restore')
            with contextlib.suppress(AssertionError):
                rig.wait(lambda: rig.controlled(t_restore), recover_timeout, 'recovery')
            time.sleep(0.5)
            t_end = time.monotonic()
        finally:
            rig.stop()
    res = analyse(rig.log, t_fault, t_restore, t_end)
    res.update(cut_s=cut_s, logs=str(log_dir), diagnostics=node_diagnostics(log_dir))
    return res


def safe_bound_s() -> float:
    """The acceptance bound on the time to a zero drive: watchdog + ramp + 3 frames."""
    return HARDWARE_WATCHDOG_S + RAMP_S + 3 * PERIOD_S


def main(argv: list[str] | None = None) -> int:
    """``python -m avc_bringup.faults tap FILE``: the observer process."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) == 2 and args[0] == 'tap':
        return tap_main(args[1])
    print('usage: python -m avc_bringup.faults tap FILE', file=sys.stderr)
    return 2


if __name__ == '__main__':
    sys.exit(main())
