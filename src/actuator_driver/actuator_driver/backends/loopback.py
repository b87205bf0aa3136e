"""The loopback backend: a plant core behind the DAQ interface, paced by the wall clock.

It stands for a rig with ideal sensors and amplifiers (the inverse of the bridge's calibration,
:class:`actuator_driver.bridge.ChannelIo`), so the bridge's whole code path (channel map,
calibration, pacing, the output buffer) closes the loop without hardware. Input frame m is
"acquired" during [t0 + m T, t0 + (m + 1) T] (T = N / fs) and returned by :meth:`read` at its
end; the output frames form a FIFO primed with ``io_delay_frames - 1`` zero frames, and the
bridge writes drive[m-1] after reading input frame m, so the drive computed from input frame k
acts during frame k + d (d = ``io_delay_frames``), as with a real duplex stream whose output
buffer holds d - 1 blocks (d = 2 is the least a frame-based stream allows). A read more than
``max_lag_frames`` late (the machine stalled) re-anchors the schedule and counts an overrun:
real time is kept, frames are not made up for.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Any, ClassVar

import numpy as np

from actuator_driver.backends import BackendError, BackendFrame
from actuator_driver.bridge import ChannelIo


class LoopbackBackend:
    """A plant core as a DAQ (see the module docstring)."""

    name = 'loopback'
    #: backend_options accepted (name -> type).
    OPTIONS: ClassVar[dict[str, Any]] = {'io_delay_frames': int, 'max_lag_frames': int,
                               'realtime': bool}

    def __init__(self, fs: float, frame_size: int, io: ChannelIo, plant: Any,
                 io_delay_frames: int = 2, max_lag_frames: int = 5,
                 realtime: bool = True) -> None:
        """Wrap ``plant`` (a gear_plant_sim Plant).

        :param io_delay_frames: d >= 2: frames from a drive's input frame to its output frame.
        :param max_lag_frames: lateness that re-anchors the schedule (an overrun).
        :param realtime: pace by the wall clock (False: as fast as read is called; tests).
        :raises BackendError: for channel counts that do not fit the plant.
        """
        if not 2 <= io_delay_frames <= 64:
            raise BackendError(f"backend 'loopback': io_delay_frames must be in [2, 64], got "
                               f'{io_delay_frames}')
        m = io.map
        if (len(m.reference_inputs), len(m.drive_outputs), len(m.error_inputs)) != (
                plant.num_references, plant.num_actuators, plant.num_errors):
            raise BackendError(
                f"backend 'loopback': the channel map has I/J/K = {len(m.reference_inputs)}/"
                f'{len(m.drive_outputs)}/{len(m.error_inputs)}, the plant '
                f'{plant.num_references}/{plant.num_actuators}/{plant.num_errors}')
        self.fs, self.n, self.io, self.plant = float(fs), int(frame_size), io, plant
        self.num_inputs, self.num_outputs = m.num_inputs, m.num_outputs
        self.io_delay_frames = int(io_delay_frames)
        self.max_lag_frames = max(1, int(max_lag_frames))
        self.realtime = realtime
        self._fifo: deque[np.ndarray] = deque(
            np.zeros((self.n, self.num_outputs)) for _ in range(self.io_delay_frames - 1))
        self._t0 = 0.0
        self._m = 0  # frames read since the (re-)anchor
        self.frames = self.overruns = self.underruns = 0
        self.late_s_max = 0.0

    def start(self) -> None:
        """Anchor the frame schedule at now."""
        self._t0 = time.monotonic()
        self._m = 0

    def resync(self) -> None:
        """Re-anchor the frame schedule at now (after the start-up handshake)."""
        self.start()

    def read(self) -> BackendFrame:
        """Wait for the end of the next frame period, step the plant, return its inputs."""
        if self.realtime:
            period = self.n / self.fs
            deadline = self._t0 + (self._m + 1) * period
            now = time.monotonic()
            if now < deadline:
                time.sleep(deadline - now)
            else:
                late = now - deadline
                self.late_s_max = max(self.late_s_max, late)
                if late > self.max_lag_frames * period:
                    self.overruns += 1
                    self._t0, self._m = now - period, 0
        self._m += 1
        if self._fifo:
            volts = self._fifo.popleft()
        else:
            self.underruns += 1
            volts = np.zeros((self.n, self.num_outputs))
        u = self.io.volts_to_drive(volts)
        x = self.plant.reference(self.n)
        out = self.plant.step(u)
        self.frames += 1
        return BackendFrame(self.io.signals_to_inputs(x, out.error), out.disturbance)

    def write(self, volts: np.ndarray) -> None:
        """Queue an output frame (the FIFO holds io_delay_frames - 1 after each read)."""
        if volts.shape != (self.n, self.num_outputs):
            raise BackendError(f'output frame of shape {volts.shape}, expected '
                               f'{(self.n, self.num_outputs)}')
        self._fifo.append(np.array(volts, dtype=float))

    def stop(self) -> None:
        """Nothing to stop (the plant simply is not stepped any more)."""

    def close(self) -> None:
        """Nothing to release."""

    def status(self) -> dict[str, Any]:
        """Frames, overruns (schedule re-anchored), underruns, worst lateness [ms], delay."""
        return {'frames': self.frames, 'overruns': self.overruns, 'underruns': self.underruns,
                'late_ms_max': round(self.late_s_max * 1e3, 3),
                'io_delay_frames': self.io_delay_frames}
