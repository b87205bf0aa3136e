"""The NI-DAQmx backend (``nidaqmx``): an NI multifunction DAQ (AI + AO on one sample clock).

An analog-input task and an analog-output task, the AO timed by the AI sample clock and
started first, so input and output stay sample-synchronous; AO regeneration is off (every
output sample is one the bridge wrote) and the output buffer is primed with
``prefill_frames`` zero frames. ``read`` blocks in ``ai.read(N)``: the device's clock paces the
bridge.

The configuration is validated before any driver call (:func:`validate_options`); a missing
package, a missing NI-DAQmx driver or a missing device is a BackendError saying which.

Options: ``device`` (default 'Dev1'), ``ai_channels`` / ``ao_channels`` (physical channel names,
default ``<device>/ai0..`` and ``<device>/ao0..``, one per bridge input / output),
``ai_range_v`` / ``ao_range_v`` (+-V, default 10), ``terminal_config`` (one of
'DEFAULT', 'RSE', 'NRSE', 'DIFF', 'PSEUDO_DIFF'; default 'DEFAULT'), ``prefill_frames``
(default 2), ``buffer_frames`` (default 20), ``timeout_s`` (default 2 s).
"""

from __future__ import annotations

import contextlib
from typing import Any, ClassVar

import numpy as np

from actuator_driver.backends import BackendError, BackendFrame

TERMINAL_CONFIGS = ('DEFAULT', 'RSE', 'NRSE', 'DIFF', 'PSEUDO_DIFF')


def validate_options(num_inputs: int, num_outputs: int, device: str = 'Dev1',
                     ai_channels: list[str] | None = None, ao_channels: list[str] | None = None,
                     ai_range_v: float = 10.0, ao_range_v: float = 10.0,
                     terminal_config: str = 'DEFAULT', prefill_frames: int = 2,
                     buffer_frames: int = 20, timeout_s: float = 2.0) -> dict[str, Any]:
    """The checked options with defaults filled in (no driver call).

    :raises BackendError: naming the bad option.
    """
    def fail(msg: str) -> BackendError:
        return BackendError(f"backend 'nidaqmx': {msg}")

    if not device or '/' in device:
        raise fail(f"device must be a device name such as 'Dev1', got {device!r}")
    ai = list(ai_channels) if ai_channels else [f'{device}/ai{c}' for c in range(num_inputs)]
    ao = list(ao_channels) if ao_channels else [f'{device}/ao{c}' for c in range(num_outputs)]
    for kind, names, count in (('ai_channels', ai, num_inputs), ('ao_channels', ao, num_outputs)):
        if len(names) != count:
            raise fail(f'{kind} needs {count} channel(s) (the channel map uses {count}), got '
                       f'{len(names)}: {names}')
        if len(set(names)) != len(names) or not all(isinstance(c, str) and '/' in c
                                                    for c in names):
            raise fail(f"{kind} must be distinct physical channels like 'Dev1/ai0', got {names}")
    for kind, rng in (('ai_range_v', ai_range_v), ('ao_range_v', ao_range_v)):
        if not 0 < float(rng) <= 10.0:
            raise fail(f'{kind} must be in (0, 10] V, got {rng}')
    if terminal_config not in TERMINAL_CONFIGS:
        raise fail(f'terminal_config must be one of {", ".join(TERMINAL_CONFIGS)}, got '
                   f'{terminal_config!r}')
    if not 1 <= prefill_frames < buffer_frames <= 1000:
        raise fail(f'need 1 <= prefill_frames < buffer_frames <= 1000, got {prefill_frames} '
                   f'and {buffer_frames}')
    if not 0 < timeout_s <= 60:
        raise fail(f'timeout_s must be in (0, 60], got {timeout_s}')
    return {'device': device, 'ai_channels': ai, 'ao_channels': ao,
            'ai_range_v': float(ai_range_v), 'ao_range_v': float(ao_range_v),
            'terminal_config': terminal_config, 'prefill_frames': int(prefill_frames),
            'buffer_frames': int(buffer_frames), 'timeout_s': float(timeout_s)}


def find_device(device: str) -> Any:
    """The nidaqmx module after checking that the package, the driver and ``device`` exist.

    :raises BackendError: saying which of the three is missing.
    """
    try:
        import nidaqmx
        import nidaqmx.system
    except ImportError as err:
        raise BackendError(f"backend 'nidaqmx' needs the Python package nidaqmx (pip install "
                           f'nidaqmx) and the NI-DAQmx driver ({err})') from None
    try:
        names = [d.name for d in nidaqmx.system.System.local().devices]
    except Exception as err:  # DaqNotFoundError, OSError, ...: no driver
        raise BackendError("backend 'nidaqmx': the NI-DAQmx driver is not installed or not "
                           'working on this machine (install NI-DAQmx from NI, then check the '
                           f'device in NI MAX / nidaqmxconfig): {type(err).__name__}: {err}') \
            from None
    if device not in names:
        raise BackendError(f"backend 'nidaqmx': no device {device!r}; devices present: "
                           f'{", ".join(names) or "none"}')
    return nidaqmx


class NiDaqBackend:
    """AI + AO tasks on one sample clock (see the module docstring)."""

    name = 'nidaqmx'
    #: backend_options accepted (name -> type).
    OPTIONS: ClassVar[dict[str, Any]] = {'device': str, 'ai_channels': list, 'ao_channels': list,
                               'ai_range_v': (float, int), 'ao_range_v': (float, int),
                               'terminal_config': str, 'prefill_frames': int,
                               'buffer_frames': int, 'timeout_s': (float, int)}

    def __init__(self, fs: float, frame_size: int, num_inputs: int, num_outputs: int,
                 **options: Any) -> None:
        """Validate the options, find the device and create the tasks (not started).

        :raises BackendError: bad options, no nidaqmx, no driver, no device, refused timing.
        """
        self.fs, self.n = float(fs), int(frame_size)
        self.num_inputs, self.num_outputs = int(num_inputs), int(num_outputs)
        self.opts = validate_options(num_inputs, num_outputs, **options)
        nidaqmx = find_device(self.opts['device'])
        from nidaqmx.constants import AcquisitionType, RegenerationMode, TerminalConfiguration
        o = self.opts
        buf = o['buffer_frames'] * self.n
        try:
            self.ai = nidaqmx.Task()
            self.ao = nidaqmx.Task()
            for ch in o['ai_channels']:
                self.ai.ai_channels.add_ai_voltage_chan(
                    ch, min_val=-o['ai_range_v'], max_val=o['ai_range_v'],
                    terminal_config=getattr(TerminalConfiguration, o['terminal_config']))
            for ch in o['ao_channels']:
                self.ao.ao_channels.add_ao_voltage_chan(ch, min_val=-o['ao_range_v'],
                                                        max_val=o['ao_range_v'])
            self.ai.timing.cfg_samp_clk_timing(self.fs, sample_mode=AcquisitionType.CONTINUOUS,
                                               samps_per_chan=buf)
            self.ao.timing.cfg_samp_clk_timing(self.fs, source=f"/{o['device']}/ai/SampleClock",
                                               sample_mode=AcquisitionType.CONTINUOUS,
                                               samps_per_chan=buf)
            self.ao.out_stream.regen_mode = RegenerationMode.DONT_ALLOW_REGENERATION
        except Exception as err:  # nidaqmx.DaqError and friends
            self.close()
            raise BackendError(f"backend 'nidaqmx': the device refused the set-up: {err}") \
                from None
        self.frames = 0

    def start(self) -> None:
        """Prime the AO buffer with zeros, start AO (waits for the AI clock), then AI."""
        try:
            for _ in range(self.opts['prefill_frames']):
                self.write(np.zeros((self.n, self.num_outputs)))
            self.ao.start()
            self.ai.start()
        except Exception as err:
            raise BackendError(f'cannot start the NI-DAQmx tasks: {err}') from None

    def resync(self) -> None:
        """Drop the samples acquired during the handshake (the AO queue keeps its order)."""
        try:
            avail = int(self.ai.in_stream.avail_samp_per_chan)
            if avail:
                self.ai.read(number_of_samples_per_channel=avail, timeout=self.opts['timeout_s'])
        except Exception as err:
            raise BackendError(f'AI flush failed: {err}') from None

    def read(self) -> BackendFrame:
        """The next N samples of every AI channel, (N, n_in) volts."""
        try:
            data = self.ai.read(number_of_samples_per_channel=self.n,
                                timeout=self.opts['timeout_s'])
        except Exception as err:
            raise BackendError(f'AI read failed: {err}') from None
        self.frames += 1
        return BackendFrame(np.asarray(data, dtype=float).reshape(self.num_inputs, self.n).T)

    def write(self, volts: np.ndarray) -> None:
        """Queue the next N samples of every AO channel."""
        data = np.ascontiguousarray(np.asarray(volts, dtype=float).T)
        try:
            self.ao.write(data if self.num_outputs > 1 else data[0], auto_start=False,
                          timeout=self.opts['timeout_s'])
        except Exception as err:
            raise BackendError(f'AO write failed: {err}') from None

    def stop(self) -> None:
        """Stop both tasks (the AO holds its last sample: the bridge wrote zeros last)."""
        for task in (getattr(self, 'ai', None), getattr(self, 'ao', None)):
            if task is not None:
                try:
                    task.stop()
                except Exception as err:
                    raise BackendError(f'stopping a task: {err}') from None

    def close(self) -> None:
        """Release the tasks."""
        for name in ('ai', 'ao'):
            task = getattr(self, name, None)
            if task is not None:
                with contextlib.suppress(Exception):  # closing a half-made task
                    task.close()
                setattr(self, name, None)

    def status(self) -> dict[str, Any]:
        """Frames read and the device."""
        return {'frames': self.frames, 'device': self.opts['device']}
