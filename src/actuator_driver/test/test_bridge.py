"""Tests of the bridge's channel map and calibration and of the loopback / NI-DAQmx backends."""

import numpy as np
import pytest

from actuator_driver.backends import BackendError, make_backend
from actuator_driver.backends.loopback import LoopbackBackend
from actuator_driver.backends.nidaq import validate_options
from actuator_driver.bridge import ChannelIo, ChannelMap, parse_list
from avc_common.config import ConfigError
from gear_plant_sim.factory import make_plant
from gear_plant_sim.fir_benchmark import S_EQ18


def make_io(i=1, j=1, k=1, **kw) -> ChannelIo:
    m = ChannelMap.from_params(i, j, k, kw.get('ref', ''), kw.get('err', ''), kw.get('drv', ''))
    return ChannelIo(m, np.full(i, kw.get('ref_sens', 1.0)), np.zeros(i),
                     np.full(k, kw.get('err_sens', 0.0102)), np.full(k, kw.get('err_off', 0.0)),
                     np.full(j, kw.get('gain', 2.0)), 30.25, kw.get('vmax', 10.0))


def test_channel_map_defaults_and_checks():
    m = ChannelMap.from_params(2, 2, 2)
    assert (m.reference_inputs, m.error_inputs, m.drive_outputs) == ((0, 1), (2, 3), (0, 1))
    m = ChannelMap.from_params(1, 1, 1, '[3]', '[0]', '[1]')
    assert (m.num_inputs, m.num_outputs) == (4, 2)
    with pytest.raises(ConfigError, match='used twice'):
        ChannelMap.from_params(1, 1, 1, '[0]', '[0]')
    with pytest.raises(ConfigError, match="'error_inputs' needs 2"):
        ChannelMap.from_params(1, 1, 2, '', '[1]')
    with pytest.raises(ConfigError, match='not valid YAML'):
        parse_list('[1,', 'x', [], 1)


def test_calibration_round_trip_and_units():
    io = make_io(ref='[2]', err='[0]', drv='[1]', err_off=0.5)
    x, e = np.array([[1.0], [2.0]]), np.array([[3.0], [-1.0]])
    volts = io.signals_to_inputs(x, e)
    np.testing.assert_allclose(volts[:, 0], e[:, 0] * 0.0102 + 0.5)  # error on input 0
    np.testing.assert_allclose(volts[:, 1], 0.0)  # unused input
    x2, e2 = io.inputs_to_signals(volts)
    np.testing.assert_allclose(x2, x)
    np.testing.assert_allclose(e2, e)
    u = np.array([[60.5], [-121.0]])  # N -> A (30.25 N/A) -> V (2 A/V)
    out = io.drive_to_volts(u)
    np.testing.assert_allclose(out, [[0.0, 1.0], [0.0, -2.0]])
    np.testing.assert_allclose(io.volts_to_drive(out), u)


def test_output_range_clips_and_counts():
    io = make_io(vmax=1.0)
    out = io.drive_to_volts(np.array([[200.0], [10.0]]))
    np.testing.assert_allclose(out[:, 0], [1.0, 10.0 / 60.5])
    assert io.clipped_samples == 1


def test_zero_sensitivity_is_refused():
    with pytest.raises(ConfigError, match='non-zero'):
        make_io(err_sens=0.0)


@pytest.mark.parametrize('delay', [2, 3, 5])
def test_loopback_delays_the_drive_by_whole_frames(delay):
    """A unit pulse in drive frame k shows S (Eq. 18) in error frame k + d, sample-exact."""
    n = 10
    io = make_io()
    opts = {'tone_hz': 0.0, 'amplitude': 0.0}  # no disturbance: e = S * u
    be = make_backend('loopback', 10_000.0, n, io, {'io_delay_frames': delay, 'realtime': False},
                      lambda: make_plant('fir-benchmark', **opts))
    assert isinstance(be, LoopbackBackend)
    be.start()
    errors = []
    for m in range(12):
        frame = be.read()
        errors.append(io.inputs_to_signals(frame.inputs)[1][:, 0])
        u = np.zeros((n, 1))
        if m - 1 == 2:  # the drive of frame 2 (written after input frame 3 was read)
            u[0, 0] = 1.0
        be.write(io.drive_to_volts(u))
    e = np.concatenate(errors)
    first = np.flatnonzero(np.abs(e) > 1e-12)[0]
    assert first == (2 + delay) * n
    np.testing.assert_allclose(e[first:first + len(S_EQ18)], S_EQ18, atol=1e-12)
    assert be.status()['underruns'] == 0


def test_loopback_options_are_checked():
    io = make_io()
    plant = lambda: make_plant('fir-benchmark')  # noqa: E731
    with pytest.raises(BackendError, match=r'io_delay_frames must be in \[2, 64\]'):
        make_backend('loopback', 1e4, 10, io, {'io_delay_frames': 1}, plant)
    with pytest.raises(BackendError, match=r"unknown option.*'delay'"):
        make_backend('loopback', 1e4, 10, io, {'delay': 2}, plant)
    with pytest.raises(BackendError, match='unknown backend'):
        make_backend('asio', 1e4, 10, io)


def test_nidaqmx_options_are_validated_before_any_driver_call():
    opts = validate_options(2, 1, device='Dev2')
    assert opts['ai_channels'] == ['Dev2/ai0', 'Dev2/ai1'] and opts['ao_channels'] == ['Dev2/ao0']
    with pytest.raises(BackendError, match='ai_channels needs 2'):
        validate_options(2, 1, ai_channels=['Dev1/ai0'])
    with pytest.raises(BackendError, match='terminal_config'):
        validate_options(1, 1, terminal_config='SINGLE')
    with pytest.raises(BackendError, match=r'ao_range_v must be in \(0, 10\]'):
        validate_options(1, 1, ao_range_v=20)
    with pytest.raises(BackendError, match="device name such as 'Dev1'"):
        validate_options(1, 1, device='Dev1/ai0')


def test_nidaqmx_without_driver_or_device_is_a_clear_error():
    """Here there is no NI-DAQmx driver (nor the package, maybe): one line saying which."""
    with pytest.raises(BackendError) as err:
        make_backend('nidaqmx', 1e4, 100, make_io(), {'device': 'Dev1'})
    msg = str(err.value)
    assert "backend 'nidaqmx'" in msg
    assert any(s in msg for s in ('pip install nidaqmx', 'NI-DAQmx driver', "no device 'Dev1'"))
