"""The drive core: control plus probe, made safe for the actuators (pure numpy, no rclpy).

Per frame of N samples and J actuators (u in N: the commanded branch blocked force, the
meaning of ``actuator/drive`` for the simulated gearbox, SPEC §3.6)::

    u_j(n) = y_j(n) + v'_j(n)                               sum of control and probe
    u_j(n) = clip(u_j(n), -F_lim, F_lim)                     F_lim = min(force_limit,
                                                               current_limit * k_i)
    |u_j(n) - u_j(n-1)| <= slew_rate / fs                    slew-rate limit (0: off)
    I_j(n) = u_j(n) / k_i                                    coil current [A], GMA model below

Safety states, checked in this order for every frame:

* a frame with a non-finite value never reaches the actuators: the whole frame is replaced by
  zeros and counted, so a NaN born anywhere upstream is stopped here;
* emergency stop (latched until :meth:`DriveCore.reset`): zeros from the next frame on, no ramp;
* not enabled (lifecycle inactive, ``enable`` off) or faulted (watchdog): the output ramps
  linearly from its last value to zero over ``ramp_time_s`` and then stays zero; zeros at once
  after undriven frames (``safe_frame(after_gap=True)``: the plant side already zeroed them).

With the default parameters (current limit above the force limit, slew limit off) the result
is exactly ``clip(y + v', -force_limit, force_limit)``: the in-process pipeline and the lock-step
graph stay bit-identical.

**GMA model** (the paper's Eqs. 8-9, as SPEC §3.6 reads them). Eq. 8, F = N I / (R_m d33), is
the blocked force only for a coupling factor k33 = 1; the linear piezomagnetic law is used
instead: free stroke x_a = d33 N I, rod stiffness k_A = E^H A / l_r. Eq. 9,
k_A (x_a - x) - k_s x = 0, with the branch compliance k_c as the spring k_s, gives the force on
the shaft k_s x = k_eq x_a with k_eq = (1/k_A + 1/k_c)^-1, so the current gain is
k_i = k_eq d33 N [N/A] (30.25 N/A for the gearbox rig: 200 N is 6.6 A), the gearbox plant's
``GearboxParams.current_gain``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from avc_common.config import ConfigError, param, validate


@dataclass
class GmaConfig:
    """Giant magnetostrictive actuator (Terfenol-D rod) parameters, SPEC §3.6 defaults."""

    gma_youngs_modulus: float = param(30e9, 'GMA rod Young modulus E^H [Pa]', lo=1e8, hi=1e12)
    gma_rod_diameter: float = param(12.7e-3, 'GMA rod diameter [m]', lo=1e-4, hi=1.0)
    gma_rod_length: float = param(50e-3, 'GMA rod length l_r [m]', lo=1e-3, hi=10.0)
    gma_d33: float = param(10e-9, 'GMA piezomagnetic constant d33 [m/A per turn]', lo=1e-12,
                           hi=1e-5)
    gma_turns: int = param(600, 'GMA coil turns N', lo=1, hi=1_000_000)
    gma_branch_stiffness: float = param(5.4e6, 'stiffness k_c in series with the rod (stinger, '
                                        'bearing, mount), the spring k_s of Eq. 9 [N/m]', lo=1.0,
                                        hi=1e12)


class GmaModel:
    """Force <-> coil current of one GMA branch (module docstring, Eqs. 8-9)."""

    def __init__(self, config: GmaConfig | None = None) -> None:
        self.config = validate(config or GmaConfig())

    @property
    def rod_stiffness(self) -> float:
        """k_A = E^H A / l_r [N/m]."""
        c = self.config
        return c.gma_youngs_modulus * math.pi * c.gma_rod_diameter ** 2 / 4.0 / c.gma_rod_length

    @property
    def branch_stiffness(self) -> float:
        """k_eq = (1/k_A + 1/k_c)^-1 [N/m] (Eq. 9 solved for the force on the shaft)."""
        return 1.0 / (1.0 / self.rod_stiffness + 1.0 / self.config.gma_branch_stiffness)

    @property
    def current_gain(self) -> float:
        """k_i = k_eq d33 N: branch blocked force per coil current [N/A]."""
        return self.branch_stiffness * self.config.gma_d33 * self.config.gma_turns

    def current(self, force: np.ndarray | float) -> np.ndarray | float:
        """Coil current [A] for a commanded branch force [N]."""
        return force / self.current_gain

    def force(self, current: np.ndarray | float) -> np.ndarray | float:
        """Branch blocked force [N] for a coil current [A]."""
        return current * self.current_gain


@dataclass
class DriveConfig:
    """Limits and safety behaviour of the actuator drive."""

    force_limit: float = param(200.0, 'largest commanded force |u| per actuator [N] (gearbox '
                               'actuators: 200 N, about 6.6 A)', lo=0.0, hi=1e6)
    current_limit: float = param(10.0, 'largest coil current |I| per actuator [A] (through the '
                                 'GMA current gain; the default never binds before the force '
                                 'limit)', lo=0.0, hi=1e4)
    slew_rate: float = param(0.0, 'largest drive rate |du/dt| per actuator [N/s] (0: off)',
                             lo=0.0, hi=1e12)
    ramp_time_s: float = param(0.05, 'disabled, deactivated or watchdog: ramp from the last '
                               'drive to zero over this time [s] (0: zero at once)', lo=0.0,
                               hi=60.0)
    watchdog_timeout_s: float = param(0.0, 'no valid control frame this long after its '
                                      'reference frame: fault, ramp to zero (0: off; the '
                                      'hardware swap turns it on) [s]', lo=0.0, hi=3600.0)


@dataclass
class DriveCounters:
    """What the drive core had to do to keep the actuators safe."""

    frames: int = 0
    clipped_samples: int = 0
    nonfinite_frames: int = 0
    extra: dict[str, int] = field(default_factory=dict)


class DriveCore:
    """Sum of control and probe, with limits, slew limit, non-finite guard, E-stop and ramp."""

    def __init__(self, config: DriveConfig, num_actuators: int, fs: float = 10_000.0,
                 gma: GmaConfig | None = None) -> None:
        """Create the core (enabled, no fault).

        :param config: limits (validated).
        :param num_actuators: J.
        :param fs: sample rate [Hz] (slew limit and ramp).
        :param gma: actuator parameters (default: SPEC §3.6).
        :raises ConfigError: for a value outside its range.
        """
        self.config = validate(config)
        if not fs > 0:
            raise ConfigError(f'fs must be > 0 Hz, got {fs}')
        self.j = num_actuators
        self.fs = float(fs)
        self.gma = GmaModel(gma)
        self.counters = DriveCounters(extra={'estop_frames': 0, 'ramp_frames': 0,
                                             'slewed_samples': 0})
        self.enabled = True
        self.estopped = False
        self.fault = ''
        self.last = np.zeros(self.j)  # last output sample (J,)
        self._ramp_from: np.ndarray | None = None  # (J,) value when the ramp started
        self._ramp_pos = 0  # samples of the ramp done

    # -- state ----------------------------------------------------------------------------
    @property
    def output_allowed(self) -> bool:
        """Whether control reaches the actuators (enabled, no E-stop, no fault)."""
        return self.enabled and not self.estopped and not self.fault

    @property
    def state(self) -> str:
        """'estop', 'fault: <why>', 'disabled' or 'active'."""
        if self.estopped:
            return 'estop'
        if self.fault:
            return f'fault: {self.fault}'
        return 'active' if self.enabled else 'disabled'

    def emergency_stop(self) -> None:
        """Latch the emergency stop: the next frame and every later one are zero."""
        self.estopped = True

    def set_fault(self, reason: str) -> None:
        """Enter the fault state (ramp to zero) until :meth:`reset`."""
        if not self.fault:
            self.fault = reason or 'fault'

    def set_enabled(self, enabled: bool) -> None:
        """Enable or disable the output (disabling ramps it to zero)."""
        self.enabled = bool(enabled)

    def reset(self) -> None:
        """Clear the E-stop and the fault (output resumes from zero)."""
        self.estopped = False
        self.fault = ''

    @property
    def force_limit(self) -> float:
        """The binding limit min(force_limit, current_limit * k_i) [N]."""
        lim = self.config.force_limit
        by_current = self.config.current_limit * self.gma.current_gain
        return by_current if by_current < lim else lim

    # -- frames ---------------------------------------------------------------------------
    def drive(self, y: np.ndarray, v: np.ndarray | None = None) -> np.ndarray:
        """Return the (N, J) drive for control y (N, J) and probe v (N, J)."""
        u = y if v is None else y + v
        if u.shape[1:] != (self.j,):
            raise ValueError(f'drive frame must have {self.j} channels, got shape {u.shape}')
        self.counters.frames += 1
        if not np.all(np.isfinite(u)):
            self.counters.nonfinite_frames += 1
            return self._emit(np.zeros_like(u))
        if not self.output_allowed:
            return self.safe_frame(u.shape[0], counted=False)
        self._ramp_from = None
        lim = self.force_limit
        over = np.abs(u) > lim
        if over.any():
            self.counters.clipped_samples += int(over.sum())
            u = np.clip(u, -lim, lim)
        if self.config.slew_rate > 0:
            u = self._slew(u)
        return self._emit(u)

    def safe_frame(self, n: int, counted: bool = True, after_gap: bool = False) -> np.ndarray:
        """The (n, J) frame when no control may or can reach the actuators.

        E-stop: zeros. Otherwise the linear ramp from the last output to zero (``ramp_time_s``),
        continued across frames, then zeros.

        :param n: samples.
        :param counted: count the frame in ``frames`` (False when :meth:`drive` did).
        :param after_gap: frames before this one got no drive frame (the watchdog answers only
            after its timeout). The plant side has then applied its own miss policy (the
            bridge: hold, then zero), so a ramp from the last output would put that value back
            on the actuators: the ramp starts from zero instead (zeros).
        """
        if counted:
            self.counters.frames += 1
        if self.estopped:
            self.counters.extra['estop_frames'] += 1
            self._ramp_from = None
            return self._emit(np.zeros((n, self.j)))
        self.counters.extra['ramp_frames'] += 1
        if self._ramp_from is None:
            start = np.zeros_like(self.last) if after_gap else self.last
            self._ramp_from, self._ramp_pos = start.copy(), 0
        ramp_n = round(self.config.ramp_time_s * self.fs)
        if ramp_n <= 0:
            return self._emit(np.zeros((n, self.j)))
        pos = self._ramp_pos + 1 + np.arange(n)
        gain = np.clip(1.0 - pos / ramp_n, 0.0, 1.0)  # (n,)
        self._ramp_pos += n
        return self._emit(gain[:, None] * self._ramp_from[None, :])

    def current(self, u: np.ndarray) -> np.ndarray:
        """Coil currents [A] of a drive frame [N] (GMA model)."""
        return np.asarray(self.gma.current(u))

    def _slew(self, u: np.ndarray) -> np.ndarray:
        """Limit |u(n) - u(n-1)| to slew_rate / fs, sample by sample (a recursion)."""
        step = self.config.slew_rate / self.fs
        out = np.empty_like(u)
        prev = self.last.copy()
        for i in range(u.shape[0]):
            prev = np.clip(u[i], prev - step, prev + step)
            out[i] = prev
        self.counters.extra['slewed_samples'] += int(np.sum(out != u))
        return out

    def _emit(self, u: np.ndarray) -> np.ndarray:
        if len(u):
            self.last = u[-1].copy()
        return u
