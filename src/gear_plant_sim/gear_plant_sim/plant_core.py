"""The interface every plant core implements (no rclpy).

A plant core advances in frames of N samples in lock-step with the controller. For one frame:

1. ``reference(n)`` returns the (n, I) reference samples the controller uses for this frame. It is
   exogenous (a synthesised tone, a tachometer-derived reference) or, for sensor references that
   the control force feeds back into, the samples of an earlier frame; either way it is known
   before the drive of this frame is.
2. ``step(u)`` applies the (n, J) actuator drive u (u[i] held over sample interval i) and returns
   the (n, K) error-sensor samples of the same frame, plus the disturbance d (the error without
   control), where the model knows it.

Frames may have any length; a correct core gives the same samples for any partition of a run.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class PlantFrame:
    """What a plant returns for one frame.

    :param error: (N, K) error-sensor samples e [sensor unit, m/s^2 for accelerometers].
    :param disturbance: (N, K) primary disturbance d at the error sensors (e with zero drive),
        or None where the model cannot tell it apart (a nonlinear plant, a rig).
    :param extras: optional named (N, M) diagnostic streams (mesh force, displacements, ...).
    """

    error: np.ndarray
    disturbance: np.ndarray | None = None
    extras: dict[str, np.ndarray] = field(default_factory=dict)


@runtime_checkable
class Plant(Protocol):
    """A plant core: reference sensors, actuators, error sensors, lock-step frames."""

    fs: float
    """Sample rate [Hz]."""

    @property
    def num_references(self) -> int:
        """I, the number of reference channels."""
        ...

    @property
    def num_actuators(self) -> int:
        """J, the number of actuator inputs."""
        ...

    @property
    def num_errors(self) -> int:
        """K, the number of error sensors."""
        ...

    @property
    def sample_index(self) -> int:
        """Index of the next sample to be produced (0 at the start of a run)."""
        ...

    def reference(self, n: int) -> np.ndarray:
        """Return the (n, I) reference samples of the next frame (once per frame, before step)."""
        ...

    def step(self, u: np.ndarray) -> PlantFrame:
        """Advance one frame of len(u) samples under the (n, J) drive u."""
        ...

    def secondary_path(self, taps: int) -> np.ndarray | None:
        """Return the true (or linearised) secondary path as (K, J, taps) FIR taps, if known."""
        ...
