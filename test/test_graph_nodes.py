"""Each node alone, started by its installed executable with a params file: bad values are
refused with a message naming the parameter and its allowed range, and the node keeps running.
"""

from __future__ import annotations

import time

import pytest

from avc_bringup.launcher import resolve_executable
from test.conftest import write_params

#: node -> (package, executable, bad start-up value, its message, bad run-time value, good one)
NODES = {
    'plant': ('gear_plant_sim', 'plant_node', ('tone_hz', -5.0),
              "'tone_hz' = -5.0 is outside the allowed range [0.0, 500000.0]",
              ('amplitude', -1.0), ('amplitude', 2.0)),
    'controller': ('anc_controller', 'controller_node', ('mu_w', -1.0),
                   "'mu_w' = -1.0 is outside the allowed range [0.0, 10.0]",
                   ('mu_q', 99.0), ('mu_w', 0.02)),
    'identifier': ('secondary_path_id', 'identifier_node', ('probe', 'loud'),
                   "'probe' = 'loud' is not one of 'energy', 'constant', 'off'",
                   ('mu_s', 1000.0), ('probe_variance', 0.01)),
    'driver': ('actuator_driver', 'driver_node', ('force_limit', -1.0),
               "'force_limit' = -1.0 is outside the allowed range [0.0, 1000000.0]",
               ('force_limit', 2e6), ('force_limit', 100.0)),
}


@pytest.mark.parametrize('name', sorted(NODES))
def test_node_refuses_bad_values_and_keeps_running(name, ros, procs, tmp_path,
                                                    monkeypatch) -> None:
    from rcl_interfaces.msg import Parameter as ParameterMsg
    from rcl_interfaces.srv import GetParameters, SetParameters
    from rclpy.parameter import Parameter

    package, exe, (bad, bad_value), message, (rt_name, rt_value), (ok_name, ok_value) = NODES[name]
    params = write_params(tmp_path / f'{name}.yaml', {bad: bad_value, 'match_timeout_s': 120.0,
                                                      'frame_size': 20})
    monkeypatch.setenv('RCUTILS_LOGGING_BUFFERED_STREAM', '0')
    cmd = [str(resolve_executable(package, exe)), '--ros-args', '--params-file', str(params),
           '-r', f'__node:={name}']
    p = procs.start(name, cmd)
    node = ros.node('param_client')
    set_client = node.create_client(SetParameters, f'/{name}/set_parameters')
    get_client = node.create_client(GetParameters, f'/{name}/get_parameters')
    ros.spin_until(lambda: (set_client.service_is_ready() and get_client.service_is_ready())
                   or p.poll() is not None, 30, f'the {name} parameter services')
    assert p.poll() is None, procs.log(name)
    deadline = time.monotonic() + 10  # (the node's log stream may be flushed a little later)
    while message not in procs.log(name) and time.monotonic() < deadline:
        time.sleep(0.05)
    log = procs.log(name)
    assert message in log and 'refused, using the default' in log, log

    def call(client, request):
        future = client.call_async(request)
        ros.spin_until(future.done, 10, f'{name} parameter service')
        return future.result()

    # the start-up value was refused: the default is in force, frame_size was taken
    got = call(get_client, GetParameters.Request(names=[bad, 'frame_size'])).values
    assert got[1].integer_value == 20

    def set_param(pname, value):
        msg: ParameterMsg = Parameter(pname, value=value).to_parameter_msg()
        return call(set_client, SetParameters.Request(parameters=[msg])).results[0]

    res = set_param(rt_name, rt_value)
    assert not res.successful and rt_name in res.reason, res.reason
    assert 'Max' in res.reason or 'allowed range' in res.reason, res.reason
    res = set_param('frame_size', 50)
    assert not res.successful and 'read-only' in res.reason
    assert set_param(ok_name, ok_value).successful
    time.sleep(0.3)
    assert p.poll() is None, f'{name} must keep running after refusals:\n{procs.log(name)}'
    assert 'Traceback' not in procs.log(name)
    assert procs.stop(name) == 0
