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
from collections.abc import Sequence
from dataclasses import dataclass, field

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


def stamp(first_sample: int, fs: float) -> Time:
    """Return the builtin_interfaces/Time of sample ``first_sample`` at rate ``fs``.

    Integer arithmetic where fs is integral, so that stamps are exact for any run length.

    :param first_sample: sample index (>= 0).
    :param fs: sample rate [Hz] (> 0).
    """
    if float(fs).is_integer():
        sec, rem = divmod(int(first_sample), int(fs))
        nanosec = (rem * 1_000_000_000) // int(fs)
    else:
        t_ns = round(first_sample * 1e9 / fs)
        sec, nanosec = divmod(t_ns, 1_000_000_000)
    return Time(sec=int(sec), nanosec=int(nanosec))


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


def decode_frame(msg: SignalFrame, channels: int | None = None, fs: float | None = None,
                 length: int | None = None) -> Frame:
    """Decode and validate a SignalFrame.

    :param msg: the message (or any object with the same fields).
    :param channels: expected C (None: any).
    :param fs: expected sample rate [Hz] (None: any positive rate).
    :param length: expected N (None: any N >= 1).
    :return: the frame, with a read-only (N, C) view of the samples.
    :raises FrameError: naming what is wrong (reason in :data:`REASONS`).
    """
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
    if not np.isfinite(data).all():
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


def decode_secondary_path(msg: SecondaryPath, sensors: int | None = None,
                          actuators: int | None = None, fs: float | None = None,
                          taps: int | None = None) -> PathEstimate:
    """Decode and validate a SecondaryPath message.

    :param msg: the message.
    :param sensors: expected K (None: any).
    :param actuators: expected J (None: any).
    :param fs: expected sample rate [Hz] (None: any).
    :param taps: expected L (None: any).
    :raises FrameError: naming what is wrong.
    """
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
