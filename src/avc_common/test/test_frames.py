"""Round trips of the SignalFrame and SecondaryPath codecs, including CDR serialisation."""

from __future__ import annotations

import array

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from avc_common.frames import (
    FrameError,
    clock_cdr,
    decode_frame,
    decode_secondary_path,
    encode_frame,
    encode_secondary_path,
    frame_to_cdr,
    secondary_path_to_cdr,
    stamp,
)
from avc_interfaces.msg import SecondaryPath, SignalFrame


def test_frame_round_trip_and_stamp() -> None:
    x = np.random.default_rng(1).standard_normal((100, 3))
    msg = encode_frame(x, first_sample=25_000, fs=10_000.0, channel_names=('a', 'b', 'c'),
                       frame_id='rig')
    assert isinstance(msg.data, array.array)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (2, 500_000_000)
    f = decode_frame(msg, channels=3, fs=10_000.0, length=100)
    assert f.first_sample == 25_000 and f.end == 25_100 and f.frame_id == 'rig'
    assert f.channel_names == ('a', 'b', 'c')
    np.testing.assert_array_equal(f.data, x)
    assert not f.data.flags.writeable


def test_frame_cdr_round_trip_is_bit_exact() -> None:
    x = np.random.default_rng(2).standard_normal((50, 2))
    raw = serialize_message(encode_frame(x, 50, 10_000.0))
    back = decode_frame(deserialize_message(raw, SignalFrame))
    np.testing.assert_array_equal(back.data, x)
    assert back.first_sample == 50 and back.fs == 10_000.0


def test_stamp_exact_for_long_runs_and_fractional_rates() -> None:
    t = stamp(10**12 + 1, 10_000.0)
    assert (t.sec, t.nanosec) == (10**8, 100_000)
    t = stamp(3, 3.5)
    assert t.sec * 10**9 + t.nanosec == round(3 / 3.5 * 1e9)


@pytest.mark.parametrize('mutate, reason', [
    (lambda m: setattr(m, 'channels', 3), 'length'),      # 8 values, 3 channels
    (lambda m: setattr(m, 'channels', 0), 'channels'),
    (lambda m: setattr(m, 'sample_rate', 0.0), 'rate'),
    (lambda m: setattr(m, 'sample_rate', 8000.0), 'rate'),
    (lambda m: m.data.__setitem__(3, float('nan')), 'non-finite'),
    (lambda m: setattr(m, 'channel_names', ['x']), 'channels'),
    (lambda m: setattr(m, 'data', array.array('d')), 'length'),
])
def test_decode_refuses_with_reason(mutate, reason) -> None:
    msg = encode_frame(np.ones((4, 2)), 0, 10_000.0)
    mutate(msg)
    with pytest.raises(FrameError) as info:
        decode_frame(msg, fs=10_000.0)
    assert info.value.reason == reason
    assert str(info.value)


def test_decode_checks_expected_shape() -> None:
    msg = encode_frame(np.ones((4, 2)), 0, 10_000.0)
    with pytest.raises(FrameError, match='2 channels, expected 1') as info:
        decode_frame(msg, channels=1)
    assert info.value.reason == 'channels'
    with pytest.raises(FrameError, match='4 samples, expected 5'):
        decode_frame(msg, length=5)


def test_encode_rejects_bad_arrays() -> None:
    with pytest.raises(ValueError, match='shape'):
        encode_frame(np.ones(4), 0, 1.0)
    with pytest.raises(ValueError, match='names'):
        encode_frame(np.ones((4, 2)), 0, 1.0, channel_names=('a',))


def test_secondary_path_round_trip_cdr() -> None:
    s = np.random.default_rng(3).standard_normal((2, 3, 16))
    msg = encode_secondary_path(s, valid_from=300, fs=10_000.0)
    back = decode_secondary_path(deserialize_message(serialize_message(msg), SecondaryPath),
                                 sensors=2, actuators=3, fs=10_000.0, taps=16)
    np.testing.assert_array_equal(back.taps, s)
    assert back.valid_from == back.first_sample == 300


def test_secondary_path_refusals() -> None:
    msg = encode_secondary_path(np.zeros((1, 1, 5)), 0, 10_000.0)
    with pytest.raises(FrameError, match='taps'):
        decode_secondary_path(msg, taps=4)
    msg.taps = 6
    with pytest.raises(FrameError) as info:
        decode_secondary_path(msg)
    assert info.value.reason == 'length'


@pytest.mark.parametrize('shape, names, frame_id, first', [
    ((10, 2), ('a', 'b'), '', 0), ((100, 1), (), 'gearbox', 123_456_789),
    ((1, 3), ('s3', 'reference_long_name', 'x'), 'rig/α', 7), ((0, 2), (), '', 5)])
def test_frame_to_cdr_equals_rclpy_serialization(shape, names, frame_id, first) -> None:
    x = np.random.default_rng(3).standard_normal(shape)
    raw = frame_to_cdr(x, first, 10_000.0, names, frame_id)
    msg = encode_frame(x, first, 10_000.0, names, frame_id)
    # rclpy reads our bytes as the message (the padding bytes rmw leaves uninitialised, so the
    # comparison is field by field), and we read rclpy's
    assert deserialize_message(raw, SignalFrame) == msg
    assert len(raw) == len(serialize_message(msg))
    if shape[0]:
        via_bytes, via_msg = decode_frame(raw), decode_frame(serialize_message(msg))
        assert via_bytes.first_sample == first and via_bytes.channel_names == tuple(names)
        assert via_bytes.frame_id == frame_id == via_msg.frame_id
        np.testing.assert_array_equal(via_bytes.data, x)
        assert not via_bytes.data.flags.writeable


def test_secondary_path_to_cdr_equals_rclpy_serialization() -> None:
    taps = np.random.default_rng(4).standard_normal((2, 2, 32))
    raw = secondary_path_to_cdr(taps, 300, 10_000.0, 'spid')
    msg = encode_secondary_path(taps, 300, 10_000.0, 'spid')
    assert deserialize_message(raw, SecondaryPath) == msg
    for est in (decode_secondary_path(raw, 2, 2, 10_000.0, 32),
                decode_secondary_path(serialize_message(msg), 2, 2, 10_000.0, 32)):
        assert est.valid_from == 300
        np.testing.assert_array_equal(est.taps, taps)


@pytest.mark.parametrize('cut', [0, 3, 20, 60, -8, -1])
def test_decode_refuses_truncated_cdr(cut) -> None:
    raw = frame_to_cdr(np.ones((10, 2)), 0, 10_000.0, ('a', 'b'))
    with pytest.raises(FrameError) as err:
        decode_frame(raw[:cut])
    assert err.value.reason == 'length' and 'SignalFrame' in str(err.value)


def test_decode_cdr_validates_like_messages() -> None:
    bad = np.ones((10, 2))
    bad[3, 1] = np.nan
    with pytest.raises(FrameError) as err:
        decode_frame(frame_to_cdr(bad, 0, 10_000.0))
    assert err.value.reason == 'non-finite'
    with pytest.raises(FrameError) as err:
        decode_frame(frame_to_cdr(np.ones((10, 2)), 0, 10_000.0), channels=3)
    assert err.value.reason == 'channels'


def test_clock_cdr_is_a_clock_message() -> None:
    from rosgraph_msgs.msg import Clock
    msg = deserialize_message(clock_cdr(123_457, 10_000.0), Clock)
    assert (msg.clock.sec, msg.clock.nanosec) == (12, 345_700_000)
