"""The hardware bridge with the loopback backend, and the safety of the lifecycle driver.

* Acceptance of issue 6: controller + identifier + driver + the bridge (loopback: the FIR
  benchmark behind the DAQ interface, real time, I/O delay d = 2 frames) free-running at
  N = 100: >= 40 dB with online identification, L_s = 256 >= d N + 5.
* E-stop: zeros from the next frame on, latched until reset; a dead (frozen) controller: the
  device gets zeros within the watchdog timeout plus the ramp.
* A NaN in a control frame never reaches actuator/drive; out-of-range limits are refused at
  configure with a clear message.
"""

from __future__ import annotations

import os
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from avc_bringup.launcher import (
    HARDWARE_WATCHDOG_S,
    apply_overrides,
    load_graph,
    resolve_executable,
    start_graph,
)

ROOT = Path(__file__).resolve().parents[1]
GRAPH = 'fir-benchmark-rig'
N = 100
FS = 10_000.0
#: the identifier and the test node's tap (plant/error), the tap (plant/disturbance)
TAPS = ['plant.error_subscribers=2', 'plant.disturbance_subscribers=1']


def graph_env() -> dict[str, str]:
    """Compiled kernels cached across processes (as ./avc sets it), so no node compiles mid-run."""
    return {'NUMBA_CACHE_DIR': os.environ.get('NUMBA_CACHE_DIR', str(ROOT / '.numba_cache'))}


def start_rig(tmp_path: Path, ros_env: dict[str, str], duration: float, sets=()) -> object:
    graph = load_graph(GRAPH)
    apply_overrides(graph, sets, duration, plant='hardware', backend='loopback')
    assert graph.node('plant').executable == 'bridge_node'
    return start_graph(graph, int(ros_env['ROS_DOMAIN_ID']), tmp_path / 'logs', env=graph_env())


class Frames:
    """SignalFrames of one topic by first_sample, with their arrival times."""

    def __init__(self, node, topic: str) -> None:
        from avc_common.qos import RECORDER
        from avc_interfaces.msg import SignalFrame
        self.data: dict[int, np.ndarray] = {}
        self.t: dict[int, float] = {}
        node.create_subscription(SignalFrame, topic, self._on, RECORDER)

    def _on(self, msg) -> None:
        k = int(msg.first_sample)
        self.data[k] = np.asarray(msg.data).reshape(-1, msg.channels).copy()
        self.t[k] = time.monotonic()

    def last(self) -> int:
        return max(self.data, default=-1)


def log_lines(handle, node: str, marker: str) -> list[str]:
    """The lines of a node's log that contain ``marker``."""
    text = handle.processes[node].log_path.read_text(errors='replace')
    return [line for line in text.splitlines() if marker in line]


def bridge_summary(handle) -> str:
    lines = log_lines(handle, 'plant', 'run complete')
    return lines[-1] if lines else ''


def dump_stacks(handle, nodes: list[str]) -> str:
    """Have the nodes write every thread's stack to their logs (SIGUSR1: faulthandler,
    avc_common.node_base.run_node); return those stacks (for a failure's message)."""
    sizes = {n: handle.processes[n].log_path.stat().st_size for n in nodes}
    for n in nodes:
        if handle.processes[n].returncode is None:
            handle.processes[n].popen.send_signal(signal.SIGUSR1)
    time.sleep(1.0)
    out = []
    for n in nodes:
        with open(handle.processes[n].log_path, errors='replace') as f:
            f.seek(sizes[n])
            out.append(f'--- {n}:\n{f.read()[-4000:]}')
    return 'the nodes\' threads:\n' + '\n'.join(out)


def watchdog_trips(handle) -> list[str]:
    """The driver's watchdog trips of a run (log lines)."""
    return log_lines(handle, 'driver', 'watchdog: no valid control frame')


def run_loopback(ros, ros_env, tmp_path: Path, attempt: int):
    """One 3-s loopback run with taps on plant/error and plant/disturbance (the tap node is
    destroyed after it: the next run's plant counts the subscribers it waits for)."""
    node = ros.node(f'tap{attempt}')
    err, dist = Frames(node, 'plant/error'), Frames(node, 'plant/disturbance')
    handle = start_rig(tmp_path / f'run{attempt}', ros_env, 3.0, TAPS)
    try:
        ros.spin_until(lambda: handle.poll() is not None, 80, 'the end of the run')
    finally:
        handle.stop()
        ros.destroy(node)
    assert handle.result == 0, handle.reason
    return handle, err, dist


@pytest.mark.timeout(150)
def test_loopback_closed_loop_attenuates_the_fir_benchmark(ros, ros_env, tmp_path) -> None:
    handle, err, dist = run_loopback(ros, ros_env, tmp_path, 0)
    if trips := watchdog_trips(handle):
        # A host stall of more than the watchdog timeout (0.2 s; seen in CI: 20 missed drive
        # frames, then 0.0 dB) trips the latched watchdog, and the
        # drive is then zero to the end: right for a rig (the E-stop test below checks that),
        # but no measurement of the loop. The run is repeated once; the second must pass.
        print(f'\nfirst run discarded, the host stalled: {trips[0]}')
        handle, err, dist = run_loopback(ros, ros_env, tmp_path, 1)
    summary = bridge_summary(handle)
    trips = watchdog_trips(handle)
    frames = round(3.0 * FS / N)
    # the tap is a test-process reader: on a loaded machine it may lose a few frames (the
    # graph's own joins would have failed the run); the tail must be there
    tail = [k for k in range((frames - 50) * N, frames * N, N) if k in err.data
            and k in dist.data]  # the last 0.5 s
    assert len(tail) >= 40, (len(err.data), len(dist.data))
    e = np.concatenate([err.data[k] for k in tail])
    d = np.concatenate([dist.data[k] for k in tail])
    att = 10 * np.log10(np.sum(d ** 2) / np.sum(e ** 2))
    missed = int(re.search(r'(\d+) missed drive frames', summary).group(1))
    print(f'\nloopback, free-running, N = {N}, d = 2 frames, L_s = 256, L_w = 32: attenuation '
          f'over the last 0.5 s {att:.1f} dB ({len(tail)} frames); bridge: {summary}')
    assert 'io_delay_frames 2' in summary
    assert not trips, f'the driver\'s watchdog tripped again: {trips}; bridge: {summary}'
    assert missed < frames // 5, summary
    assert att >= 40.0, summary


@pytest.mark.timeout(90)
def test_estop_latches_and_the_watchdog_zeroes_a_dead_controller(ros, ros_env,
                                                                 tmp_path) -> None:
    from std_srvs.srv import Trigger
    node = ros.node('safety')
    drive = Frames(node, 'actuator/drive')
    output = Frames(node, 'bridge/output')
    estop = node.create_client(Trigger, '/driver/emergency_stop')
    reset = node.create_client(Trigger, '/driver/reset')
    handle = start_rig(tmp_path, ros_env, 1.0, ['driver.drive_subscribers=2',
                                                 'plant.duration_s=0',  # until stopped
                                                 'plant.publish_output=true'])
    ramp = 0.05  # driver.yaml ramp_time_s

    def call(client, what: str) -> str:
        assert client.wait_for_service(timeout_sec=10.0), what
        fut = client.call_async(Trigger.Request())
        ros.spin_until(fut.done, 10, what)
        assert fut.result().success, fut.result().message
        return fut.result().message

    def nonzero_after(k0: int) -> bool:
        return any(k > k0 and np.any(v != 0) for k, v in drive.data.items())

    try:
        # free-running (after the 50 handshake frames), drive non-zero
        ros.spin_until(lambda: drive.last() >= 80 * N and nonzero_after(60 * N), 60,
                       'a non-zero drive while free-running')
        # E-stop: every frame after the one already out is zero, latched for 0.3 s
        msg = call(estop, 'the E-stop')
        k_stop = int(re.search(r'after drive frame (-?\d+)', msg).group(1))
        ros.spin_until(lambda: drive.last() >= k_stop + 30 * N, 10, '30 frames after the E-stop')
        after = [k for k in drive.data if k > k_stop]
        assert after and all(np.all(drive.data[k] == 0) for k in after), 'E-stop not at once'
        # reset: control comes back
        k_reset = int(re.search(r'after drive frame (-?\d+)', call(reset, 'reset')).group(1))
        ros.spin_until(lambda: nonzero_after(k_reset), 10, 'the drive after the reset')
        ros.spin_until(lambda: drive.last() >= k_reset + 20 * N, 10, 'frames after the reset')
        # the controller dies (frozen with SIGSTOP: to DDS it is still there, so only the
        # watchdog can tell; a SIGKILL would leave Fast DDS port files that `fastdds shm clean`
        # does not remove): within the watchdog timeout plus the ramp the device gets zeros.
        # Measured at the device (bridge/output, what the bridge wrote for each drive frame):
        # either the driver's watchdog zeroes the drive, or, when the bridge's publish of
        # plant/reference waits for the frozen reader (Fast DDS's shared memory; the device
        # loop goes on, avc_common.outbox) and no reference reaches the driver, the bridge's
        # miss policy holds the last drive max_held_frames (5) frames, then writes zeros.
        controller = handle.processes['controller'].popen
        controller.send_signal(signal.SIGSTOP)
        t_kill, k_kill = time.monotonic(), drive.last()
        time.sleep(0.01)
        ros.spin_until(lambda: time.monotonic() - t_kill > 1.0, 5, 'one second after the kill')
        # the frames of the first 0.8 s after the kill (the bridge is paced by the wall clock)
        k_end = k_kill + round(0.8 * FS / N) * N
        controller.send_signal(signal.SIGCONT)  # the outbox's queued publishes go out
        ros.spin_until(lambda: output.last() >= k_end, 10, 'the output frames of the outage')
        window = [k for k in sorted(output.data) if k_kill < k <= k_end]
        zeros = [k for k in window if all(np.all(output.data[j] == 0) for j in window if j >= k)]
        if len(window) < (k_end - k_kill) // N - 2 or not zeros:
            raise AssertionError(f'{len(window)} output frames after the kill, zero from '
                                 f'{zeros[:1]}; ' + dump_stacks(handle, ['plant', 'driver']))
        zero_from = zeros[0]
        # in the graph's time (the bridge's frames are paced by the clock: frame k at k N / fs),
        # not in this process's, whose callbacks may run late on a loaded machine
        t_zero = (zero_from - k_kill) / FS
        # the driver's watchdog: its first zero drive frame after the kill (none: no reference
        # reached it, the bridge's publisher waiting for the frozen reader)
        wd = min((k for k in drive.data if k > k_kill and np.all(drive.data[k] == 0)),
                 default=None)
        print(f'\nE-stop after frame {k_stop // N}: zero from the next frame; controller dead '
              f'after frame {k_kill // N}: the device got zeros from frame {zero_from // N}, '
              f'{t_zero * 1e3:.0f} ms later (bound: watchdog {HARDWARE_WATCHDOG_S * 1e3:.0f} ms '
              f'+ ramp {ramp * 1e3:.0f} ms + 3 frames; the bridge holds a missing drive 5 frames, '
              'then zeros); the driver\'s watchdog zeroed the drive from ' +
              (f'frame {wd // N}' if wd is not None else 'no frame (no reference reached it)'))
        assert t_zero <= HARDWARE_WATCHDOG_S + ramp + 3 * N / FS, t_zero
    finally:
        handle.processes['controller'].popen.send_signal(signal.SIGCONT)
        t_stop = time.monotonic()
        handle.stop()
        print(f'stopped in {time.monotonic() - t_stop:.2f} s: {handle.returncodes()}, '
              f'killed {handle.killed}')
    # every node stops on SIGINT after the freeze (a SIGKILL leaves Fast DDS references in the
    # test process's ports, which the harness then reports as left behind)
    assert not handle.killed, (handle.killed, handle.returncodes())


def driver_cmd(*params: str, params_file: Path | None = None) -> list[str]:
    cmd = [str(resolve_executable('actuator_driver', 'driver_node')), '--ros-args']
    if params_file is not None:
        cmd += ['--params-file', str(params_file)]
    for p in params:
        cmd += ['-p', p]
    return cmd


@pytest.mark.timeout(60)
def test_nan_in_a_control_frame_never_reaches_the_drive(ros, procs) -> None:
    from avc_common.frames import encode_frame
    from avc_common.qos import LOCKSTEP
    from avc_interfaces.msg import SignalFrame
    node = ros.node('fake_peers')
    drive = Frames(node, 'actuator/drive')
    pub_c = node.create_publisher(SignalFrame, 'anc/control', LOCKSTEP)
    pub_p = node.create_publisher(SignalFrame, 'spid/probe', LOCKSTEP)
    procs.start('driver', driver_cmd('frame_size:=10'))
    ros.spin_until(lambda: pub_c.get_subscription_count() and pub_p.get_subscription_count()
                   and node.count_publishers('actuator/drive'), 20, 'the driver')
    time.sleep(0.5)  # the driver's own matching (wait_for_peers polls every 50 ms)
    rng = np.random.default_rng(0)
    for k in range(10):
        y = rng.standard_normal((10, 2))  # J + K = 2 channels: y then q
        if k == 5:
            y[3, 0] = np.nan
        pub_c.publish(encode_frame(y, k * 10, FS))
        pub_p.publish(encode_frame(0.01 * np.ones((10, 1)), k * 10, FS))
        ros.spin_until(lambda k=k: k * 10 in drive.data, 10, f'drive frame {k}')
    frames = [drive.data[k * 10] for k in range(10)]
    assert all(np.all(np.isfinite(u)) for u in frames)
    assert np.all(frames[5] == 0.0)
    assert all(np.any(frames[k] != 0.0) for k in range(10) if k != 5)


@pytest.mark.timeout(60)
def test_out_of_range_limits_are_refused_at_configure(ros, procs, tmp_path) -> None:
    """configure fails naming each bad limit; the node stays UNCONFIGURED (drive zero) until
    the value is set right and configure is called again."""
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetState
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    bad = tmp_path / 'driver.yaml'
    bad.write_text('/**:\n  ros__parameters:\n    force_limit: -5.0\n    slew_rate: -1.0\n')
    p = procs.start('driver', driver_cmd(params_file=bad))
    node = ros.node('manager')
    get = node.create_client(GetState, '/driver/get_state')
    change = node.create_client(ChangeState, '/driver/change_state')
    setp = node.create_client(SetParameters, '/driver/set_parameters')
    assert get.wait_for_service(timeout_sec=20) and setp.wait_for_service(timeout_sec=20)

    def call(client, req):
        fut = client.call_async(req)
        ros.spin_until(fut.done, 10, str(type(req)))
        return fut.result()

    assert call(get, GetState.Request()).current_state.label == 'unconfigured'
    deadline = time.monotonic() + 10
    while 'configure refused' not in procs.log('driver') and time.monotonic() < deadline:
        time.sleep(0.05)
    log = procs.log('driver')
    assert ("configure refused: parameter 'force_limit' = -5.0 is outside the allowed range "
            '[0.0, 1000000.0]') in log, log
    assert "'slew_rate' = -1.0" in log and 'Traceback' not in log
    assert p.poll() is None
    # fix the values at run time, configure again
    msgs = [Parameter('force_limit', value=150.0).to_parameter_msg(),
            Parameter('slew_rate', value=0.0).to_parameter_msg()]
    assert all(r.successful for r in call(setp, SetParameters.Request(parameters=msgs)).results)
    tid = Transition(id=Transition.TRANSITION_CONFIGURE)
    assert call(change, ChangeState.Request(transition=tid)).success
    assert call(get, GetState.Request()).current_state.label == 'inactive'


@pytest.mark.timeout(60)
def test_lifecycle_transitions_gate_the_drive(ros, procs) -> None:
    """autostart:=false: unconfigured and inactive answer with zeros; active lets control
    through; deactivate ramps to zero (ramp_time_s = 0: at once)."""
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetState

    from avc_common.frames import encode_frame
    from avc_common.qos import LOCKSTEP
    from avc_interfaces.msg import SignalFrame
    node = ros.node('manager')
    drive = Frames(node, 'actuator/drive')
    pub_c = node.create_publisher(SignalFrame, 'anc/control', LOCKSTEP)
    pub_p = node.create_publisher(SignalFrame, 'spid/probe', LOCKSTEP)
    change = node.create_client(ChangeState, '/driver/change_state')
    get = node.create_client(GetState, '/driver/get_state')
    procs.start('driver', driver_cmd('frame_size:=10', 'autostart:=false', 'ramp_time_s:=0.0'))
    assert change.wait_for_service(timeout_sec=20) and get.wait_for_service(timeout_sec=20)
    ros.spin_until(lambda: pub_c.get_subscription_count() and pub_p.get_subscription_count()
                   and node.count_publishers('actuator/drive'), 20, 'the driver')
    time.sleep(0.5)
    k = 0

    def state() -> str:
        fut = get.call_async(GetState.Request())
        ros.spin_until(fut.done, 10, 'get_state')
        return fut.result().current_state.label

    def transition(tid: int) -> None:
        fut = change.call_async(ChangeState.Request(transition=Transition(id=tid)))
        ros.spin_until(fut.done, 10, f'transition {tid}')
        assert fut.result().success

    def frame() -> np.ndarray:
        nonlocal k
        pub_c.publish(encode_frame(np.ones((10, 2)), k * 10, FS))
        pub_p.publish(encode_frame(np.zeros((10, 1)), k * 10, FS))
        ros.spin_until(lambda: k * 10 in drive.data, 10, f'drive frame {k}')
        k += 1
        return drive.data[(k - 1) * 10]

    assert state() == 'unconfigured'
    assert np.all(frame() == 0.0)
    transition(Transition.TRANSITION_CONFIGURE)
    assert state() == 'inactive'
    assert np.all(frame() == 0.0)
    transition(Transition.TRANSITION_ACTIVATE)
    assert state() == 'active'
    assert np.all(frame() == 1.0)
    transition(Transition.TRANSITION_DEACTIVATE)
    assert state() == 'inactive'
    assert np.all(frame() == 0.0)
