"""The plant node alone, started by its installed executable, driven by a test node."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from avc_bringup.launcher import resolve_executable
from avc_common.frames import decode_frame, encode_frame
from avc_common.qos import LOCKSTEP
from test.conftest import write_params

N, FS = 50, 10_000.0


def plant_cmd(params_file: Path, *extra: str) -> list[str]:
    """The plant node's installed executable with --ros-args."""
    exe = resolve_executable('gear_plant_sim', 'plant_node')
    return [str(exe), '--ros-args', '--params-file', str(params_file), *extra,
            '-r', '__node:=plant']


class EchoDriver:
    """Test node: answers each reference[k] with a zero drive[k]; records what the plant sends."""

    def __init__(self, ros, echo: bool = True) -> None:
        from rosgraph_msgs.msg import Clock

        from avc_interfaces.msg import SignalFrame
        self.node = node = ros.node('echo_driver')
        self.refs, self.errors, self.dists, self.clocks, self.t_err = [], [], [], [], []
        self.echo = echo
        self.pub = node.create_publisher(SignalFrame, 'actuator/drive', LOCKSTEP)
        node.create_subscription(SignalFrame, 'plant/reference', self.on_ref, LOCKSTEP)
        node.create_subscription(SignalFrame, 'plant/error', self.on_err, LOCKSTEP)
        node.create_subscription(SignalFrame, 'plant/disturbance',
                                 lambda m: self.dists.append(decode_frame(m)), LOCKSTEP)
        node.create_subscription(Clock, '/clock', lambda m: self.clocks.append(m.clock), 10)

    def on_ref(self, msg) -> None:
        f = decode_frame(msg)
        self.refs.append(f)
        if self.echo:
            self.pub.publish(encode_frame(np.zeros((f.length, 1)), f.first_sample, f.fs))

    def on_err(self, msg) -> None:
        self.errors.append(decode_frame(msg))
        self.t_err.append(time.monotonic())


def test_plant_lockstep_run_is_exact_and_exits_0(ros, procs, tmp_path) -> None:
    frames = 40
    params = write_params(tmp_path / 'plant.yaml', plant='fir-benchmark', frame_size=N, fs=FS,
                          duration_s=frames * N / FS, meas_noise_std=0.1, seed=7)
    drv = EchoDriver(ros)
    p = procs.start('plant', plant_cmd(params))
    ros.spin_until(lambda: p.poll() is not None or len(drv.errors) == frames, 30,
                   'the plant to finish')
    assert p.wait(10) == 0, procs.log('plant')
    ros.spin_until(lambda: len(drv.errors) == len(drv.dists) == frames
                   and drv.clocks[-1].sec + drv.clocks[-1].nanosec > 0 and len(drv.clocks) > frames,
                   5, 'the last frames')
    assert [f.first_sample for f in drv.errors] == [k * N for k in range(frames)]
    assert len(drv.refs) == frames and drv.errors[0].fs == FS
    # the same numbers as the core in-process (lock-step: bit-identical)
    from gear_plant_sim.factory import make_plant
    core = make_plant('fir-benchmark', fs=FS, seed=7, meas_noise_std=0.1)
    for ref, err in zip(drv.refs, drv.errors, strict=True):
        np.testing.assert_array_equal(ref.data, core.reference(N))
        np.testing.assert_array_equal(err.data, core.step(np.zeros((N, 1))).error)
    assert len(drv.dists) == frames
    last = drv.clocks[-1]
    assert last.sec + last.nanosec * 1e-9 == pytest.approx(frames * N / FS)
    assert 'run complete: 40 frames' in procs.log('plant')
    rate = (frames - 1) / (drv.t_err[-1] - drv.t_err[0])
    print(f'plant <-> test node lock-step: {rate:.0f} frames/s, N = {N}')


def test_bad_parameters_refused_node_keeps_running(ros, procs, tmp_path) -> None:
    from rcl_interfaces.msg import Parameter as ParameterMsg
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    params = write_params(tmp_path / 'plant.yaml', plant='fir-benchmark', match_timeout_s=60.0)
    drv = EchoDriver(ros, echo=False)
    p = procs.start('plant', plant_cmd(params, '-p', 'frame_size:=0', '-p', 'fs:=10000'))
    ros.spin_until(lambda: len(drv.refs) == 1 or p.poll() is not None, 30, 'reference[0]')
    assert p.poll() is None, procs.log('plant')
    assert drv.refs[0].length == 100                       # the default N is used
    assert drv.refs[0].fs == FS                            # fs:=10000 (an int) was taken
    assert "'frame_size' = 0 is outside the allowed range [1, 1000]" in procs.log('plant')

    client = drv.node.create_client(SetParameters, '/plant/set_parameters')
    ros.spin_until(client.service_is_ready, 20, 'the plant parameter service')

    def set_param(name: str, value: object) -> object:
        msg: ParameterMsg = Parameter(name, value=value).to_parameter_msg()
        future = client.call_async(SetParameters.Request(parameters=[msg]))
        ros.spin_until(future.done, 10, f'set_parameters {name}')
        return future.result().results[0]

    res = set_param('meas_noise_std', -1.0)
    assert not res.successful
    # rclpy's descriptor check (closed range) answers before the node's own callback
    assert 'meas_noise_std' in res.reason and 'Max: 1000000.0' in res.reason
    res = set_param('miss_policy', 'later')
    assert not res.successful and "'hold', 'zero'" in res.reason
    res = set_param('frame_size', 10)
    assert not res.successful and 'read-only' in res.reason
    assert set_param('tone_hz', 250.0).successful
    time.sleep(0.2)
    assert p.poll() is None, 'the plant must keep running after refusals'
    assert procs.stop('plant') == 0


def test_plant_peer_timeout_is_a_clear_error(procs, tmp_path) -> None:
    params = write_params(tmp_path / 'plant.yaml', match_timeout_s=0.5)
    p = procs.start('plant', plant_cmd(params))
    assert p.wait(20) == 1
    log = procs.log('plant')
    assert 'peers not matched after 0.5 s' in log and 'actuator/drive publishers: 0 of 1' in log
    assert 'Traceback' not in log


def test_unknown_plant_option_is_one_line(procs, tmp_path) -> None:
    params = write_params(tmp_path / 'plant.yaml', plant_options='{bogus: 1}')
    p = procs.start('plant', plant_cmd(params))
    assert p.wait(20) == 2
    log = procs.log('plant')
    assert "unknown option(s) 'bogus' of plant 'fir-benchmark'" in log
    assert 'Traceback' not in log


def test_lockstep_stall_is_reported_not_a_hang(ros, procs, tmp_path) -> None:
    params = write_params(tmp_path / 'plant.yaml', stall_timeout_s=1.0)
    drv = EchoDriver(ros, echo=False)  # matched, but never answers reference[0]
    p = procs.start('plant', plant_cmd(params))
    ros.spin_until(lambda: p.poll() is not None, 30, 'the plant to give up')
    assert p.returncode == 1 and len(drv.refs) == 1
    log = procs.log('plant')
    assert 'stalled: no actuator/drive frame 0' in log and 'Traceback' not in log


@pytest.mark.timeout(120)
def test_gearbox_node_publishes_states_true_path_and_state_diagnostics(ros, procs,
                                                                      tmp_path) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import QoSProfile

    from avc_common.frames import decode_secondary_path
    from avc_common.qos import ESTIMATE
    from avc_interfaces.msg import SecondaryPath, SignalFrame
    from gear_plant_sim.factory import make_plant

    frames, n = 30, 100
    params = write_params(tmp_path / 'plant.yaml', plant='gearbox', frame_size=n, fs=FS,
                          duration_s=frames * n / FS, publish_states=True, true_path_taps=64,
                          speed_steps='[[0.15, 1000.0]]', seed=3)
    node = ros.node('gearbox_echo')
    pub = node.create_publisher(SignalFrame, 'actuator/drive', LOCKSTEP)
    states, paths, diags = [], [], []

    def on_ref(msg) -> None:
        f = decode_frame(msg)
        pub.publish(encode_frame(np.zeros((f.length, 2)), f.first_sample, f.fs))

    node.create_subscription(SignalFrame, 'plant/reference', on_ref, LOCKSTEP)
    node.create_subscription(SignalFrame, 'plant/error', lambda m: None, LOCKSTEP)
    node.create_subscription(SignalFrame, 'plant/states', lambda m: states.append(decode_frame(m)),
                             LOCKSTEP)
    node.create_subscription(SecondaryPath, 'plant/true_path',
                             lambda m: paths.append(decode_secondary_path(m)), ESTIMATE)
    node.create_subscription(DiagnosticArray, '/diagnostics', lambda m: diags.extend(
        {kv.key: kv.value for kv in s.values} for s in m.status if s.hardware_id == 'plant'),
        QoSProfile(depth=50))
    p = procs.start('plant', plant_cmd(params))
    ros.spin_until(lambda: p.poll() is not None, 60, 'the gearbox plant to finish')
    assert p.returncode == 0, procs.log('plant')
    ros.spin_until(lambda: len(states) == frames and len(paths) == 2
                   and any('mesh_force_mean_N' in d for d in diags), 10, 'states and paths')
    assert states[0].channel_names[:2] == ('mesh_force', 'contact')
    assert [f.first_sample for f in states] == [k * n for k in range(frames)]
    # the same states and linearised paths as the core in-process (zero drive)
    core = make_plant('gearbox', fs=FS, seed=3)
    want_paths = [core.secondary_path(64)]
    for k in range(frames):
        if k * n == 1500:
            core.set_speed(1000.0)
            want_paths.append(core.secondary_path(64))
        core.reference(n)
        out = core.step(np.zeros((n, 2)))
        np.testing.assert_array_equal(states[k].data[:, 0], out.extras['mesh_force'][:, 0])
    assert [e.valid_from for e in paths] == [0, 1500]
    for got, want in zip(paths, want_paths, strict=True):
        np.testing.assert_array_equal(got.taps, want)
    last = next(d for d in reversed(diags) if 'mesh_force_mean_N' in d)
    assert float(last['mesh_force_mean_N']) > 0 and 0 <= float(last['contact_loss_fraction']) <= 1
