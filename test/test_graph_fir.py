"""The 4-process lock-step graphs run; fir-benchmark equals the cores chained in-process."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import yaml

from avc_bringup.launcher import find_config, load_graph, start_graph
from avc_common.frames import decode_frame
from avc_common.qos import LOCKSTEP

FRAMES = 60


def node_params(graph, name: str) -> dict:
    """The parameters a node of the graph gets from its files and inline values."""
    spec = graph.node(name)
    out: dict = {}
    for f in spec.params:
        out.update(yaml.safe_load(Path(f).read_text())['/**']['ros__parameters'])
    out.update(spec.parameters)
    return out


def config(cls, params: dict):
    names = {f.name for f in dataclasses.fields(cls)}
    return cls(**{k: v for k, v in params.items() if k in names})


def in_process(graph, frames: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The same four cores chained without ROS, in the order of DESIGN.md §4."""
    from actuator_driver.drive import DriveConfig, DriveCore
    from anc_controller.fxlms import AdaptiveController, ControllerConfig
    from gear_plant_sim.factory import make_plant
    from secondary_path_id.identifier import IdentifierConfig, OnlineIdentifier

    pp, cp = node_params(graph, 'plant'), node_params(graph, 'controller')
    ip, dp = node_params(graph, 'identifier'), node_params(graph, 'driver')
    n = pp['frame_size']
    plant = make_plant('fir-benchmark', fs=pp['fs'], seed=pp['seed'], tone_hz=pp['tone_hz'],
                       amplitude=pp['amplitude'], meas_noise_std=pp['meas_noise_std'])
    ident = OnlineIdentifier(config(IdentifierConfig, ip), 1, 1)
    ctrl = AdaptiveController(config(ControllerConfig, cp), 1, 1, 1, cp['s_hat_taps'])
    drv = DriveCore(config(DriveConfig, dp), 1)
    s_hat, v = ident.s_hat.copy(), ident.probe(n)
    errors, controls = [], []
    for _ in range(frames):
        out = ctrl.control(plant.reference(n), s_hat)
        controls.append(np.hstack((out.y, out.q)))
        e = plant.step(drv.drive(out.y, v)).error
        errors.append(e)
        io = ident.update(e, v, out.q)
        s_hat, v = ident.s_hat.copy(), ident.probe(n)
        ctrl.update(e, io.e_w, io.e_s)
    return errors, controls


def test_fir_benchmark_graph_runs_and_matches_in_process(ros, ros_env, tmp_path) -> None:
    from avc_interfaces.msg import SignalFrame
    graph = load_graph(find_config('graphs', 'fir-benchmark'))
    n, fs = node_params(graph, 'plant')['frame_size'], node_params(graph, 'plant')['fs']
    tap = ros.node('tap')
    errors, controls = {}, {}
    tap.create_subscription(SignalFrame, 'plant/error',
                            lambda m: errors.__setitem__(m.first_sample, decode_frame(m).data),
                            LOCKSTEP)
    tap.create_subscription(SignalFrame, 'anc/control',
                            lambda m: controls.__setitem__(m.first_sample, decode_frame(m).data),
                            LOCKSTEP)
    log_dir = tmp_path / 'logs'
    # the tap is one more subscriber of plant/error and anc/control: the count-based waits of
    # the plant and the controller must include it
    handle = start_graph(graph, domain_id=int(ros_env['ROS_DOMAIN_ID']), log_dir=log_dir,
                         duration=FRAMES * n / fs,
                         sets=['plant.error_subscribers=3', 'controller.control_subscribers=3'])
    try:
        ros.spin_until(lambda: handle.poll() is not None, 60, 'the fir-benchmark run')
        ros.spin_until(lambda: len(errors) == FRAMES, 5, 'the last error frames')
    finally:
        handle.stop()
    logs = {name: (log_dir / f'{name}.log').read_text() for name in handle.processes}
    assert handle.result == 0, handle.reason + '\n' + '\n'.join(logs.values())
    assert set(handle.returncodes().values()) == {0}
    assert 'Traceback' not in ''.join(logs.values())
    m = re.search(r'(\d+) frames/s, real-time factor ([\d.]+)', logs['plant'])
    print(f'\n4-process lock-step ring, N = {n}: {m.group(1)} frames/s, RTF {m.group(2)}')
    want_e, want_c = in_process(graph, FRAMES)
    assert sorted(errors) == [k * n for k in range(FRAMES)]
    for k in range(FRAMES):  # bit-identical, frame by frame
        np.testing.assert_array_equal(controls[k * n], want_c[k], err_msg=f'control[{k}]')
        np.testing.assert_array_equal(errors[k * n], want_e[k], err_msg=f'error[{k}]')


def test_gearbox_graph_runs(ros_env, tmp_path) -> None:
    import pytest
    pytest.importorskip('gear_plant_sim.gearbox')
    handle = start_graph('gearbox', domain_id=int(ros_env['ROS_DOMAIN_ID']),
                         log_dir=tmp_path / 'logs', duration=0.1)
    try:
        status = handle.wait(90)
    finally:
        handle.stop()
    log = (tmp_path / 'logs' / 'plant.log').read_text()
    assert status == 0, handle.reason + '\n' + log
    assert 'I/J/K = 6/2/2' in log and 'run complete: 10 frames' in log
