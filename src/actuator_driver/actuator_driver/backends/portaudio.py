"""The PortAudio backend (``sounddevice``): a full-duplex audio interface as the DAQ.

USB audio interfaces are a common DAQ for ANC rigs (DC-coupled ones for low frequencies). One
duplex stream with ``blocksize = N``: PortAudio's callback (its own real-time thread) copies
each input block into a queue and takes the next output block from another; an empty output
queue plays zeros (an underrun, counted). ``read`` waits on the input queue, so the device's
clock paces the bridge. The output queue is primed with ``prefill_frames`` zero blocks: the
drive of input frame k then plays during frame k + 1 + prefill_frames + the device's own
latency (measured here against a JACK server: see test/test_hardware_portaudio.py).

Samples are floats in [-1, 1] full scale: set the bridge's ``output_limit_v: 1.0`` and the
sensitivities in full scale per unit.

Options: ``device`` (name substring or index; default: PortAudio's default), ``latency``
('low', 'high' or seconds), ``prefill_frames`` (default 1), ``timeout_s`` (read; default 2 s).
"""

from __future__ import annotations

import queue
from typing import Any, ClassVar

import numpy as np

from actuator_driver.backends import BackendError, BackendFrame


def import_sounddevice() -> Any:
    """``import sounddevice``, or a BackendError saying what to install."""
    try:
        import sounddevice
    except ImportError as err:
        raise BackendError(f"backend 'portaudio' needs the Python package sounddevice (pip "
                           f'install sounddevice) and libportaudio2 ({err})') from None
    except OSError as err:  # the package is there, the PortAudio library is not
        raise BackendError("backend 'portaudio': the PortAudio library is missing (Debian: "
                           f'apt-get install libportaudio2): {err}') from None
    return sounddevice


class PortAudioBackend:
    """A PortAudio duplex stream as the DAQ (see the module docstring)."""

    name = 'portaudio'
    #: backend_options accepted (name -> type).
    OPTIONS: ClassVar[dict[str, Any]] = {'device': (str, int), 'latency': (str, float, int),
                               'prefill_frames': int, 'timeout_s': (float, int)}

    def __init__(self, fs: float, frame_size: int, num_inputs: int, num_outputs: int,
                 device: str | int | None = None, latency: str | float = 'low',
                 prefill_frames: int = 1, timeout_s: float = 2.0) -> None:
        """Check the device and the settings (nothing is started).

        :raises BackendError: no PortAudio, no such device, or settings it refuses.
        """
        self.sd = sd = import_sounddevice()
        self.fs, self.n = float(fs), int(frame_size)
        self.num_inputs, self.num_outputs = int(num_inputs), int(num_outputs)
        if not 0 <= prefill_frames <= 64:
            raise BackendError(f"backend 'portaudio': prefill_frames must be in [0, 64], got "
                               f'{prefill_frames}')
        self.prefill_frames, self.timeout_s, self.latency = prefill_frames, timeout_s, latency
        try:
            devices = sd.query_devices()
        except sd.PortAudioError as err:
            raise BackendError(f"backend 'portaudio': cannot list the devices: {err}") from None
        if not len(devices):
            raise BackendError("backend 'portaudio': no audio device (is the audio server, "
                               'e.g. JACK, running?)')
        self.device = device
        try:
            info = sd.query_devices(device)
            sd.check_input_settings(device=device, channels=self.num_inputs,
                                    samplerate=self.fs, dtype='float32')
            sd.check_output_settings(device=device, channels=self.num_outputs,
                                     samplerate=self.fs, dtype='float32')
        except (ValueError, sd.PortAudioError) as err:
            names = '; '.join(f"{i}: {d['name']} ({d['max_input_channels']} in, "
                              f"{d['max_output_channels']} out)" for i, d in enumerate(devices))
            raise BackendError(f"backend 'portaudio': device {device!r} cannot do "
                               f'{self.num_inputs} in / {self.num_outputs} out at {self.fs} Hz: '
                               f'{err}; devices: {names}') from None
        self.device_name = info['name']
        self._in: queue.Queue[np.ndarray] = queue.Queue()
        self._out: queue.Queue[np.ndarray] = queue.Queue()
        self._stream: Any = None
        self.frames = self.underruns = self.xruns = self.dropped = 0
        self.stream_latency: tuple[float, float] | None = None

    def _callback(self, indata: np.ndarray, outdata: np.ndarray, frames: int, _time: Any,
                  status: Any) -> None:
        if status:
            self.xruns += 1
        self._in.put(indata.copy())
        try:
            outdata[:] = self._out.get_nowait()
        except queue.Empty:
            self.underruns += 1
            outdata.fill(0.0)

    def start(self) -> None:
        """Open and start the duplex stream, outputs primed with zero blocks."""
        sd = self.sd
        for _ in range(self.prefill_frames):
            self._out.put(np.zeros((self.n, self.num_outputs), dtype=np.float32))
        try:
            self._stream = sd.Stream(samplerate=self.fs, blocksize=self.n, device=self.device,
                                     channels=(self.num_inputs, self.num_outputs),
                                     dtype='float32', latency=self.latency,
                                     callback=self._callback)
            self._stream.start()
        except sd.PortAudioError as err:
            raise BackendError(f'cannot start the stream on {self.device_name!r}: {err}') \
                from None
        self.stream_latency = tuple(self._stream.latency)

    def resync(self) -> None:
        """Drop the input blocks queued during the handshake (counted as ``dropped``)."""
        while True:
            try:
                self._in.get_nowait()
            except queue.Empty:
                return
            self.dropped += 1

    def read(self) -> BackendFrame:
        """The next input block, (N, n_in) floats (full scale 1.0)."""
        try:
            block = self._in.get(timeout=self.timeout_s)
        except queue.Empty:
            raise BackendError(f'no input block from {self.device_name!r} within '
                               f'{self.timeout_s} s (stream stopped?)') from None
        self.frames += 1
        return BackendFrame(block.astype(float))

    def write(self, volts: np.ndarray) -> None:
        """Queue the next output block."""
        self._out.put(np.asarray(volts, dtype=np.float32).reshape(self.n, self.num_outputs))

    def stop(self) -> None:
        """Stop the stream (PortAudio then outputs nothing: silence)."""
        if self._stream is not None:
            try:
                self._stream.stop()
            except self.sd.PortAudioError as err:
                raise BackendError(f'stopping the stream: {err}') from None

    def close(self) -> None:
        """Close the stream."""
        if self._stream is not None:
            self._stream.close()
            self._stream = None

    def status(self) -> dict[str, Any]:
        """Blocks, output underruns, PortAudio xruns, the stream's (input, output) latency."""
        out: dict[str, Any] = {'frames': self.frames, 'underruns': self.underruns,
                               'xruns': self.xruns, 'dropped': self.dropped,
                               'device': self.device_name}
        if self.stream_latency is not None:
            out['latency_in_ms'] = round(self.stream_latency[0] * 1e3, 3)
            out['latency_out_ms'] = round(self.stream_latency[1] * 1e3, 3)
        return out
