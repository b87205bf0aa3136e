"""DAQ backends of the hardware bridge: one interface, chosen by name (no rclpy).

A backend moves frames of N samples between the bridge and a device, paced by the device's
clock (the loopback: by the wall clock)::

    backend.start()
    while running:
        frame = backend.read()     # blocks until input frame m is complete: (N, n_in) volts
        backend.write(volts)       # queues the next output frame: (N, n_out) volts
    backend.stop(); backend.close()

An output frame written after input frame m has been read reaches the device at the next
output block at the earliest, so a drive computed from input frame k is on the outputs during
frame k + d with d >= 2 (the delay the online identification absorbs). Each backend lives in
its own module, imported only when chosen; a missing package, driver or device is a
:class:`BackendError` with a message saying what to install or connect, never a traceback.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from actuator_driver.bridge import ChannelIo

#: Backend names accepted by :func:`make_backend`.
BACKENDS = ('loopback', 'portaudio', 'nidaqmx')


class BackendError(RuntimeError):
    """A backend that cannot be opened or failed while running (message says why)."""


@dataclass
class BackendFrame:
    """One input frame.

    :param inputs: (N, n_in) volts of the physical inputs.
    :param disturbance: (N, K) primary disturbance at the error sensors, where a model knows
        it (the loopback's plant core), else None.
    :param info: per-frame facts (e.g. the device's input time).
    """

    inputs: np.ndarray
    disturbance: np.ndarray | None = None
    info: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class Backend(Protocol):
    """A DAQ backend (see the module docstring)."""

    name: str
    num_inputs: int
    num_outputs: int

    def start(self) -> None:
        """Start the streams (outputs zero until the first write)."""
        ...

    def read(self) -> BackendFrame:
        """Block until the next input frame is complete and return it."""
        ...

    def write(self, volts: np.ndarray) -> None:
        """Queue the next (N, n_out) output frame."""
        ...

    def resync(self) -> None:
        """After the start-up handshake: drop the input frames queued meanwhile and go on
        from the next one the device delivers (the loopback: re-anchor its clock at now)."""
        ...

    def stop(self) -> None:
        """Stop the streams, outputs at zero."""
        ...

    def close(self) -> None:
        """Release the device."""
        ...

    def status(self) -> dict[str, Any]:
        """Counters and facts for /diagnostics (underruns, latency, ...)."""
        ...


def check_options(name: str, options: dict[str, Any], known: dict[str, type | tuple]) -> None:
    """Raise BackendError for an unknown option or one of the wrong type."""
    unknown = sorted(set(options) - set(known))
    if unknown:
        raise BackendError(f'backend {name!r}: unknown option(s) {unknown}; known: '
                           f'{sorted(known)}')
    for key, kind in known.items():
        if key in options and options[key] is not None and not isinstance(options[key], kind):
            raise BackendError(f'backend {name!r}: option {key!r} has the wrong type '
                               f'({type(options[key]).__name__}: {options[key]!r})')


#: Frames a backend's buffers hold a drive, by name: (option, its default, frames added to it).
_BUFFERING = {'loopback': ('io_delay_frames', 2, 0), 'portaudio': ('prefill_frames', 1, 1),
              'nidaqmx': ('prefill_frames', 2, 1)}


def buffer_delay_frames(name: str, options: dict[str, Any] | None = None) -> int:
    """The frames d between a drive's input frame and its output frame that the backend's own
    buffering makes (the loopback: ``io_delay_frames``; PortAudio and NI-DAQmx: the output
    queue primed with ``prefill_frames`` zero frames, plus the one frame a drive of input frame
    k waits for the next output block). A lower bound of the rig's I/O delay: a device's
    converter and driver latency come on top (measure it: ``actuator_driver.latency``). At
    least 2 (the least a frame-based duplex stream allows); 2 for an unknown name or a bad
    option (the backend itself refuses those when it opens).
    """
    option, default, extra = _BUFFERING.get(name, ('', 2, 0))
    value = (options or {}).get(option, default) if option else default
    if not isinstance(value, int) or isinstance(value, bool):
        value = default
    return max(2, value + extra)


def make_backend(name: str, fs: float, frame_size: int, io: ChannelIo,
                 options: dict[str, Any] | None = None,
                 plant_factory: Callable[[], Any] | None = None) -> Backend:
    """Build (open) the backend called ``name``.

    :param name: one of :data:`BACKENDS`.
    :param fs: sample rate [Hz].
    :param frame_size: N.
    :param io: channel map and calibration (the loopback's ideal rig uses its inverses).
    :param options: the backend's own options (``backend_options`` of the bridge).
    :param plant_factory: loopback: builds the plant core.
    :raises BackendError: naming the problem (unknown backend, missing package or device).
    """
    options = dict(options or {})
    if name == 'loopback':
        from actuator_driver.backends.loopback import LoopbackBackend
        if plant_factory is None:
            raise BackendError("backend 'loopback' needs a plant core")
        return LoopbackBackend(fs, frame_size, io, plant_factory(), **_opts(name, options,
                                                                               LoopbackBackend))
    if name == 'portaudio':
        from actuator_driver.backends.portaudio import PortAudioBackend
        return PortAudioBackend(fs, frame_size, io.map.num_inputs, io.map.num_outputs,
                                **_opts(name, options, PortAudioBackend))
    if name == 'nidaqmx':
        from actuator_driver.backends.nidaq import NiDaqBackend
        return NiDaqBackend(fs, frame_size, io.map.num_inputs, io.map.num_outputs,
                            **_opts(name, options, NiDaqBackend))
    raise BackendError(f'unknown backend {name!r}; one of {", ".join(BACKENDS)}')


def _opts(name: str, options: dict[str, Any], cls: Any) -> dict[str, Any]:
    check_options(name, options, cls.OPTIONS)
    return options
