"""SignalFrame and SecondaryPath codecs: numpy arrays <-> avc_interfaces messages.

A frame is N samples of C channels, row-major (sample, channel), stamped with the index of its
first sample and the sample rate; ``header.stamp`` is the time of the first sample,
``first_sample / fs`` (simulated time in lock-step mode). Encoding uses the fast path measured in
DESIGN.md §8 (``array.array('d', arr.tobytes())``); decoding is a zero-copy view
(``np.asarray(msg.data)``), made read-only so no consumer can alter a frame another one shares.

Decoding validates and raises :class:`FrameError` with a machine-readable ``reason`` (one of
:data:`REASONS`, the same keys the frame join counts) and a message naming what is wrong.
"""

from __future__ import annotations

import array
import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time

from avc_interfaces.msg import SecondaryPath, SignalFrame

#: Refusal reasons shared by the codecs and the frame join (diagnostics counter keys).
REASONS = ('channels', 'length', 'rate', 'non-finite', 'duplicate', 'stale', 'gap')

#: Relative tolerance on sample-rate equality.
RATE_RTOL = 1e-9


class FrameError(ValueError):
    """A frame that does not fit: ``reason`` is one of :data:`REASONS`, ``str(e)`` says why."""

    def __init__(self, reason: str, message: str) -> None:
        """Build the error.

        :param reason: counter key, one of :data:`REASONS`.
        :param message: human-readable explanation naming the offending value.
        """
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class Frame:
    """A decoded signal frame.

    :param first_sample: index of the first sample in the run.
    :param fs: sample rate [Hz].
    :param data: (N, C) float64 samples (read-only view of the message buffer).
    :param channel_names: empty or C names.
    :param frame_id: header.frame_id (the rig or plant that produced it).
    """

    first_sample: int
    fs: float
    data: np.ndarray
    channel_names: tuple[str, ...] = ()
    frame_id: str = ''

    @property
    def length(self) -> int:
        """N, the number of samples."""
        return self.data.shape[0]

    @property
    def channels(self) -> int:
        """C, the number of channels."""
        return self.data.shape[1]

    @property
    def end(self) -> int:
        """Index of the sample after the last one (first_sample of the next frame)."""
        return self.first_sample + self.data.shape[0]


@dataclass(frozen=True)
class PathEstimate:
    """A decoded secondary-path estimate S-hat, in force from sample ``valid_from`` on.

    :param valid_from: first sample index from which the estimate is in force.
    :param fs: sample rate of the taps [Hz].
    :param taps: (K, J, L) impulse responses.
    """

    valid_from: int
    fs: float
    taps: np.ndarray = field(repr=False)

    @property
    def first_sample(self) -> int:
        """Alias of ``valid_from``, so that estimates can be joined like frames."""
        return self.valid_from


def stamp_parts(first_sample: int, fs: float) -> tuple[int, int]:
    """(sec, nanosec) of sample ``first_sample`` at rate ``fs``: integer arithmetic where fs is
    integral, so that stamps are exact for any run length."""
    if float(fs).is_integer():
        sec, rem = divmod(int(first_sample), int(fs))
        nanosec = (rem * 1_000_000_000) // int(fs)
    else:
        t_ns = round(first_sample * 1e9 / fs)
        sec, nanosec = divmod(t_ns, 1_000_000_000)
    return int(sec), int(nanosec)


def stamp(first_sample: int, fs: float) -> Time:
    """Return the builtin_interfaces/Time of sample ``first_sample`` at rate ``fs``.

    :param first_sample: sample index (>= 0).
    :param fs: sample rate [Hz] (> 0).
    """
    sec, nanosec = stamp_parts(first_sample, fs)
    return Time(sec=sec, nanosec=nanosec)


def encode_frame(samples: np.ndarray, first_sample: int, fs: float,
                 channel_names: Sequence[str] = (), frame_id: str = '',
                 msg: SignalFrame | None = None) -> SignalFrame:
    """Encode an (N, C) array as a SignalFrame.

    :param samples: (N, C) samples (any float dtype; converted to float64 C order).
    :param first_sample: index of the first sample in the run.
    :param fs: sample rate [Hz].
    :param channel_names: empty or exactly C names.
    :param frame_id: header.frame_id.
    :param msg: optional message instance to fill (reuse avoids an allocation).
    :return: the filled message.
    :raises ValueError: if the array is not 2-D or the names do not match C.
    """
    arr = np.ascontiguousarray(samples, dtype=np.float64)
    if arr.ndim != 2:
        raise ValueError(f'a frame must be an (N, C) array, got shape {arr.shape}')
    if channel_names and len(channel_names) != arr.shape[1]:
        raise ValueError(f'{len(channel_names)} channel names for {arr.shape[1]} channels')
    m = SignalFrame() if msg is None else msg
    m.header.stamp = stamp(first_sample, fs)
    m.header.frame_id = frame_id
    m.first_sample = int(first_sample)
    m.sample_rate = float(fs)
    m.channels = arr.shape[1]
    m.channel_names = list(channel_names)
    m.data = array.array('d', arr.tobytes())
    return m


def check_frame(frame: Frame, channels: int | None = None, fs: float | None = None,
                length: int | None = None) -> None:
    """Raise FrameError if the frame's shape or rate differs from the expected ones.

    :param frame: the decoded frame.
    :param channels: expected C (None: any).
    :param fs: expected sample rate [Hz] (None: any).
    :param length: expected N (None: any).
    """
    if channels is not None and frame.channels != channels:
        raise FrameError('channels', f'{frame.channels} channels, expected {channels}')
    if length is not None and frame.length != length:
        raise FrameError('length', f'{frame.length} samples, expected {length}')
    if fs is not None and not math.isclose(frame.fs, fs, rel_tol=RATE_RTOL):
        raise FrameError('rate', f'sample rate {frame.fs} Hz, expected {fs} Hz')


def decode_frame(msg: SignalFrame | bytes, channels: int | None = None, fs: float | None = None,
                 length: int | None = None, finite: bool = True) -> Frame:
    """Decode and validate a SignalFrame.

    :param msg: the message (or any object with the same fields), or its serialized CDR bytes
        (a ``raw=True`` subscription: no Python message is built, see :func:`frame_to_cdr`).
    :param channels: expected C (None: any).
    :param fs: expected sample rate [Hz] (None: any positive rate).
    :param length: expected N (None: any N >= 1).
    :param finite: refuse a frame with a NaN or Inf (False: the caller guards them itself).
    :return: the frame, with a read-only (N, C) view of the samples.
    :raises FrameError: naming what is wrong (reason in :data:`REASONS`).
    """
    if isinstance(msg, (bytes, bytearray, memoryview)):
        msg = _FrameFields.from_cdr(msg)
    c = int(msg.channels)
    if c < 1:
        raise FrameError('channels', f'channels = {c}, must be >= 1')
    data = np.asarray(msg.data, dtype=np.float64)
    if data.size == 0 or data.size % c:
        raise FrameError('length', f'{data.size} values do not make whole samples of {c} channels')
    rate = float(msg.sample_rate)
    if not (math.isfinite(rate) and rate > 0):
        raise FrameError('rate', f'sample rate {rate} Hz, must be finite and > 0')
    names = tuple(msg.channel_names)
    if names and len(names) != c:
        raise FrameError('channels', f'{len(names)} channel names for {c} channels')
    data = data.reshape(-1, c)
    data.flags.writeable = False
    frame = Frame(first_sample=int(msg.first_sample), fs=rate, data=data, channel_names=names,
                  frame_id=msg.header.frame_id)
    check_frame(frame, channels, fs, length)
    if finite and not np.isfinite(data).all():
        bad = np.argwhere(~np.isfinite(data))[0]
        raise FrameError('non-finite', f'non-finite value {data[tuple(bad)]} at sample {bad[0]}, '
                         f'channel {bad[1]}')
    return frame


def encode_secondary_path(taps: np.ndarray, valid_from: int, fs: float, frame_id: str = '',
                          msg: SecondaryPath | None = None) -> SecondaryPath:
    """Encode a (K, J, L) FIR estimate as a SecondaryPath message.

    :param taps: (K, J, L) impulse responses.
    :param valid_from: first sample from which it is in force (stamped as the header time).
    :param fs: sample rate of the taps [Hz].
    :param frame_id: header.frame_id.
    :param msg: optional message instance to fill.
    :raises ValueError: if taps is not 3-D.
    """
    arr = np.ascontiguousarray(taps, dtype=np.float64)
    if arr.ndim != 3:
        raise ValueError(f'a secondary path must be a (K, J, L) array, got shape {arr.shape}')
    m = SecondaryPath() if msg is None else msg
    m.header.stamp = stamp(valid_from, fs)
    m.header.frame_id = frame_id
    m.valid_from = int(valid_from)
    m.sample_rate = float(fs)
    m.sensors, m.actuators, m.taps = arr.shape
    m.data = array.array('d', arr.tobytes())
    return m


def decode_secondary_path(msg: SecondaryPath | bytes, sensors: int | None = None,
                          actuators: int | None = None, fs: float | None = None,
                          taps: int | None = None) -> PathEstimate:
    """Decode and validate a SecondaryPath message.

    :param msg: the message, or its serialized CDR bytes (see :func:`secondary_path_to_cdr`).
    :param sensors: expected K (None: any).
    :param actuators: expected J (None: any).
    :param fs: expected sample rate [Hz] (None: any).
    :param taps: expected L (None: any).
    :raises FrameError: naming what is wrong.
    """
    if isinstance(msg, (bytes, bytearray, memoryview)):
        msg = _PathFields.from_cdr(msg)
    shape = (int(msg.sensors), int(msg.actuators), int(msg.taps))
    if min(shape) < 1:
        raise FrameError('channels', f'shape (K, J, L) = {shape}, every size must be >= 1')
    for got, want, what in zip(shape, (sensors, actuators, taps),
                               ('sensors', 'actuators', 'taps'), strict=True):
        if want is not None and got != want:
            raise FrameError('length' if what == 'taps' else 'channels',
                             f'{got} {what}, expected {want}')
    data = np.asarray(msg.data, dtype=np.float64)
    if data.size != shape[0] * shape[1] * shape[2]:
        raise FrameError('length', f'{data.size} values for shape (K, J, L) = {shape}')
    rate = float(msg.sample_rate)
    if not (math.isfinite(rate) and rate > 0) or (
            fs is not None and not math.isclose(rate, fs, rel_tol=RATE_RTOL)):
        raise FrameError('rate', f'sample rate {rate} Hz, expected {fs if fs else "> 0"} Hz')
    if not np.isfinite(data).all():
        raise FrameError('non-finite', 'non-finite tap in the secondary-path estimate')
    data = data.reshape(shape)
    data.flags.writeable = False
    return PathEstimate(valid_from=int(msg.valid_from), fs=rate, taps=data)


# -- serialized (CDR) fast path -------------------------------------------------------------
# rclpy can publish bytes and deliver bytes (``raw=True``). Building a Python message costs
# a Header, a Time and a SignalFrame __init__ plus rclpy's conversion to C, about a third of
# a node's CPU per frame on this project's graphs; the CDR layout of these two flat messages is
# simple (XCDR1, as rmw_fastrtps and rosbags write it: 4-byte encapsulation header, then
# fields aligned to their size relative to the payload start), so the codecs here write and
# read it directly; rclpy reads these bytes back as the same message (test_frames.py).

_CDR_LE = b'\x00\x01\x00\x00'  # encapsulation: CDR, little endian


class _CdrWriter:
    """Append-only little-endian CDR payload."""

    def __init__(self) -> None:
        self.buf = bytearray(_CDR_LE)

    def align(self, size: int) -> None:
        pad = -(len(self.buf) - 4) % size
        if pad:
            self.buf.extend(bytes(pad))

    def pack(self, fmt: str, size: int, *values: Any) -> None:
        self.align(size)
        self.buf.extend(struct.pack('<' + fmt, *values))

    def string(self, text: str) -> None:
        data = text.encode() + b'\x00'
        self.pack('I', 4, len(data))
        self.buf.extend(data)

    def doubles(self, arr: np.ndarray) -> None:
        self.pack('I', 4, arr.size)
        self.align(8)
        self.buf.extend(arr.tobytes())


class _CdrReader:
    """Sequential CDR payload reader; malformed input raises FrameError('length')."""

    def __init__(self, raw: bytes | bytearray | memoryview, what: str) -> None:
        self.raw = raw if isinstance(raw, bytes) else bytes(raw)
        self.what = what
        if len(self.raw) < 4 or self.raw[1] not in (0, 1):
            raise FrameError('length', f'{what}: not a CDR message ({len(self.raw)} bytes)')
        self.order = '<' if self.raw[1] == 1 else '>'
        self.off = 4

    def unpack(self, fmt: str, size: int) -> tuple[Any, ...]:
        self.off += -(self.off - 4) % size
        try:
            values = struct.unpack_from(self.order + fmt, self.raw, self.off)
        except struct.error:
            raise FrameError('length', f'{self.what}: truncated CDR message '
                             f'({len(self.raw)} bytes)') from None
        self.off += struct.calcsize(fmt)
        return values

    def string(self) -> str:
        (n,) = self.unpack('I', 4)
        if n < 1 or self.off + n > len(self.raw):
            raise FrameError('length', f'{self.what}: bad string length {n} in CDR message')
        text = self.raw[self.off:self.off + n - 1].decode(errors='replace')
        self.off += n
        return text

    def doubles(self) -> np.ndarray:
        (n,) = self.unpack('I', 4)
        self.off += -(self.off - 4) % 8
        if self.off + 8 * n > len(self.raw):
            raise FrameError('length', f'{self.what}: {n} values announced, '
                             f'{(len(self.raw) - self.off) // 8} present')
        return np.frombuffer(self.raw, dtype=self.order + 'f8', count=n, offset=self.off)


@dataclass(frozen=True)
class _Header:
    frame_id: str


@dataclass(frozen=True)
class _FrameFields:
    """The fields of a SignalFrame read from CDR (what decode_frame reads of a message)."""

    header: _Header
    first_sample: int
    sample_rate: float
    channels: int
    channel_names: tuple[str, ...]
    data: np.ndarray

    @classmethod
    def from_cdr(cls, raw: bytes | bytearray | memoryview) -> _FrameFields:
        fast = _frame_fields_le(raw)
        if fast is not None:
            return fast
        r = _CdrReader(raw, 'SignalFrame')
        r.unpack('iI', 4)  # header.stamp: first_sample / fs, redundant
        frame_id = r.string()
        first_sample, rate = r.unpack('Qd', 8)
        (channels,) = r.unpack('I', 4)
        (count,) = r.unpack('I', 4)
        names = tuple(r.string() for _ in range(min(count, 4096)))
        return cls(_Header(frame_id), first_sample, rate, channels, names, r.doubles())


_U32 = struct.Struct('<I')
_QDII = struct.Struct('<QdII')  # first_sample, sample_rate, channels, len(channel_names)


def _le_header(raw: Any) -> tuple[str, int] | None:
    """(header.frame_id, offset of the next 8-aligned field) of a little-endian CDR message
    that starts with a std_msgs/Header; None for anything else (the general reader then runs
    and names the fault). The fast paths below read the usual case in a few precompiled
    unpacks."""
    if not (isinstance(raw, bytes) and len(raw) >= 48 and raw[:2] == b'\x00\x01'):
        return None
    n = _U32.unpack_from(raw, 12)[0]  # frame_id length (after the 8-byte stamp)
    off = 16 + n
    if n < 1 or off > len(raw):
        return None
    return raw[16:off - 1].decode(errors='replace'), off + -(off - 4) % 8


def _le_doubles(raw: bytes, off: int, values: int) -> np.ndarray | None:
    """The float64 sequence of ``values`` elements at the next 8-aligned offset, or None."""
    off += -(off - 4) % 8
    if off + 8 * values > len(raw):
        return None
    return np.frombuffer(raw, dtype='<f8', count=values, offset=off)


def _frame_fields_le(raw: Any) -> _FrameFields | None:
    """_FrameFields.from_cdr, usual case (see _le_header)."""
    try:
        head = _le_header(raw)
        if head is None:
            return None
        frame_id, off = head
        first_sample, rate, channels, count = _QDII.unpack_from(raw, off)
        off += 24
        names = []
        for _ in range(count):
            off += -(off - 4) % 4
            m = _U32.unpack_from(raw, off)[0]
            if m < 1 or off + 4 + m > len(raw):
                return None
            names.append(raw[off + 4:off + 3 + m].decode(errors='replace'))
            off += 4 + m
        off += -(off - 4) % 4
        data = _le_doubles(raw, off + 4, _U32.unpack_from(raw, off)[0])
    except struct.error:
        return None
    if data is None:
        return None
    return _FrameFields(_Header(frame_id), first_sample, rate, channels, tuple(names), data)


@dataclass(frozen=True)
class _PathFields:
    """The fields of a SecondaryPath read from CDR."""

    valid_from: int
    sample_rate: float
    sensors: int
    actuators: int
    taps: int
    data: np.ndarray

    @classmethod
    def from_cdr(cls, raw: bytes | bytearray | memoryview) -> _PathFields:
        fast = _path_fields_le(raw)
        if fast is not None:
            return fast
        r = _CdrReader(raw, 'SecondaryPath')
        r.unpack('iI', 4)
        r.string()
        valid_from, rate = r.unpack('Qd', 8)
        sensors, actuators, taps = r.unpack('III', 4)
        return cls(valid_from, rate, sensors, actuators, taps, r.doubles())


def clock_cdr(first_sample: int, fs: float) -> bytes:
    """The CDR bytes of a rosgraph_msgs/Clock at sample ``first_sample`` (for publish(bytes))."""
    return _CDR_LE + struct.pack('<iI', *stamp_parts(first_sample, fs))


def frame_to_cdr(samples: np.ndarray, first_sample: int, fs: float,
                 channel_names: Sequence[str] = (), frame_id: str = '') -> bytes:
    """:func:`encode_frame`, serialized: the CDR bytes of the SignalFrame, for
    ``publisher.publish(bytes)`` (same arguments and checks)."""
    arr = np.ascontiguousarray(samples, dtype=np.float64)
    if arr.ndim != 2:
        raise ValueError(f'a frame must be an (N, C) array, got shape {arr.shape}')
    if channel_names and len(channel_names) != arr.shape[1]:
        raise ValueError(f'{len(channel_names)} channel names for {arr.shape[1]} channels')
    # Written in one pass with the alignment worked out here (the layout of _CdrWriter, which
    # test_frames.py checks against rclpy); offsets below are relative to the payload start.
    fid = frame_id.encode() + b'\x00'
    parts = [_CDR_LE, struct.pack('<iII', *stamp_parts(first_sample, fs), len(fid)), fid]
    off = 12 + len(fid)
    pad = -off % 8
    parts.append(bytes(pad) + _QDII.pack(int(first_sample), float(fs), arr.shape[1],
                                         len(channel_names)))
    off += pad + 24
    for name in channel_names:
        data = name.encode() + b'\x00'
        pad = -off % 4
        parts.append(bytes(pad) + _U32.pack(len(data)) + data)
        off += pad + 4 + len(data)
    pad = -off % 4
    off += pad + 4
    pad8 = -off % 8
    parts.append(bytes(pad) + _U32.pack(arr.size) + bytes(pad8) + arr.tobytes())
    return b''.join(parts)


def secondary_path_to_cdr(taps: np.ndarray, valid_from: int, fs: float,
                          frame_id: str = '') -> bytes:
    """:func:`encode_secondary_path`, serialized (CDR bytes of the SecondaryPath)."""
    arr = np.ascontiguousarray(taps, dtype=np.float64)
    if arr.ndim != 3:
        raise ValueError(f'a secondary path must be a (K, J, L) array, got shape {arr.shape}')
    w = _CdrWriter()
    w.pack('iI', 4, *stamp_parts(valid_from, fs))
    w.string(frame_id)
    w.pack('QdIII', 8, int(valid_from), float(fs), *arr.shape)
    w.doubles(arr)
    return bytes(w.buf)


_QDIIII = struct.Struct('<QdIIII')  # valid_from, sample_rate, sensors, actuators, taps, len(data)


def _path_fields_le(raw: Any) -> _PathFields | None:
    """_PathFields.from_cdr, usual case (see _le_header)."""
    try:
        head = _le_header(raw)
        if head is None:
            return None
        off = head[1]
        valid_from, rate, sensors, actuators, taps, values = _QDIIII.unpack_from(raw, off)
        data = _le_doubles(raw, off + 32, values)
    except struct.error:
        return None
    if data is None:
        return None
    return _PathFields(valid_from, rate, sensors, actuators, taps, data)
