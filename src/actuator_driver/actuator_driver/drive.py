"""The drive core: control plus probe, made safe for the actuators (pure numpy, no rclpy).

    drive_j(n) = clip(y_j(n) + v'_j(n), -u_max, u_max)

A frame with a non-finite value never reaches the actuators: the whole frame is replaced by
zeros and the event is counted, so a NaN born anywhere upstream is stopped here. The
lifecycle, slew limit, watchdog and E-stop of the hardware issue build on this core.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from avc_common.config import param, validate


@dataclass
class DriveConfig:
    """Limits of the actuator drive."""

    force_limit: float = param(200.0, 'largest commanded force |u| per actuator [N] (gearbox '
                               'actuators: 200 N, about 6.6 A)', lo=0.0, hi=1e6)


@dataclass
class DriveCounters:
    """What the drive core had to do to keep the actuators safe."""

    frames: int = 0
    clipped_samples: int = 0
    nonfinite_frames: int = 0
    extra: dict[str, int] = field(default_factory=dict)


class DriveCore:
    """Sum of control and probe, with the force limit and the non-finite guard."""

    def __init__(self, config: DriveConfig, num_actuators: int) -> None:
        self.config = validate(config)
        self.j = num_actuators
        self.counters = DriveCounters()

    def drive(self, y: np.ndarray, v: np.ndarray | None = None) -> np.ndarray:
        """Return the (N, J) drive for control y (N, J) and probe v (N, J)."""
        u = y if v is None else y + v
        if u.shape[1:] != (self.j,):
            raise ValueError(f'drive frame must have {self.j} channels, got shape {u.shape}')
        self.counters.frames += 1
        if not np.all(np.isfinite(u)):
            self.counters.nonfinite_frames += 1
            return np.zeros_like(u)
        lim = self.config.force_limit
        over = np.abs(u) > lim
        if over.any():
            self.counters.clipped_samples += int(over.sum())
            u = np.clip(u, -lim, lim)
        return u
