"""Channel map and calibration of the hardware bridge (pure numpy, no rclpy).

The bridge exchanges frames of volts with a DAQ backend (``n_in`` physical inputs, ``n_out``
physical outputs) and frames in SI units with the graph::

    x_i(n) = (V_in[ref_i](n) - ref_offset_i) / ref_sensitivity_i       plant/reference [unit]
    e_k(n) = (V_in[err_k](n) - err_offset_k) / err_sensitivity_k       plant/error [m/s^2]
    V_out[drv_j](n) = clip(u_j(n) / (k_i g_j), -V_max, V_max)          actuator/drive u [N]

with sensitivities in V per unit (an accelerometer of 100 mV/g: 0.0102 V/(m/s^2)), the GMA
current gain k_i [N/A] (:class:`actuator_driver.drive.GmaModel`) and the amplifier's
transconductance g_j [A/V]; V_max is the output range of the DAQ (a sound card: 1.0 full
scale). Physical channels not in the map are read and ignored, or written as zero.

:meth:`ChannelIo.signals_to_inputs` and :meth:`ChannelIo.volts_to_drive` are the inverses: a
loopback rig with ideal sensors and amplifiers (``backends.loopback``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import yaml

from avc_common.config import ConfigError


def parse_list(text: str, name: str, default: Sequence[float], count: int,
               kind: type = float) -> np.ndarray:
    """A per-channel parameter: '' (the default), a YAML scalar (every channel) or a list.

    :raises ConfigError: naming the parameter for bad YAML or a wrong length.
    """
    if isinstance(text, str) and not text.strip():
        values = list(default)
    else:
        try:
            raw = yaml.safe_load(text) if isinstance(text, str) else text
        except yaml.YAMLError as err:
            raise ConfigError(f'parameter {name!r} is not valid YAML: {err}') from None
        values = [raw] * count if isinstance(raw, (int, float)) else raw
        if not isinstance(values, list) or not all(isinstance(v, (int, float))
                                                   and not isinstance(v, bool) for v in values):
            raise ConfigError(f'parameter {name!r} must be a number or a list of numbers, '
                              f'got {text!r}')
    if len(values) != count:
        raise ConfigError(f'parameter {name!r} needs {count} value(s), got {len(values)}: '
                          f'{values}')
    return np.asarray(values, dtype=kind)


@dataclass
class ChannelMap:
    """Which physical channel carries which signal (0-based backend channel indices)."""

    reference_inputs: tuple[int, ...]
    error_inputs: tuple[int, ...]
    drive_outputs: tuple[int, ...]

    def __post_init__(self) -> None:
        ins = (*self.reference_inputs, *self.error_inputs)
        if not self.reference_inputs or not self.error_inputs or not self.drive_outputs:
            raise ConfigError('channel map: every one of reference_inputs, error_inputs and '
                              'drive_outputs needs at least one channel')
        if min((*ins, *self.drive_outputs)) < 0:
            raise ConfigError('channel map: channel indices must be >= 0')
        if len(set(ins)) != len(ins):
            raise ConfigError(f'channel map: an input is used twice: reference '
                              f'{list(self.reference_inputs)}, error {list(self.error_inputs)}')
        if len(set(self.drive_outputs)) != len(self.drive_outputs):
            raise ConfigError('channel map: an output is used twice: '
                              f'{list(self.drive_outputs)}')

    @property
    def num_inputs(self) -> int:
        """Physical inputs the backend must open (highest index + 1)."""
        return max((*self.reference_inputs, *self.error_inputs)) + 1

    @property
    def num_outputs(self) -> int:
        """Physical outputs the backend must open (highest index + 1)."""
        return max(self.drive_outputs) + 1

    @classmethod
    def from_params(cls, i: int, j: int, k: int, reference_inputs: str = '',
                    error_inputs: str = '', drive_outputs: str = '') -> ChannelMap:
        """From the node's YAML-list parameters ('' = references, then errors; outputs 0..J-1)."""
        ref = parse_list(reference_inputs, 'reference_inputs', range(i), i, int)
        err = parse_list(error_inputs, 'error_inputs', range(i, i + k), k, int)
        drv = parse_list(drive_outputs, 'drive_outputs', range(j), j, int)
        return cls(tuple(int(c) for c in ref), tuple(int(c) for c in err),
                   tuple(int(c) for c in drv))


class ChannelIo:
    """Volts <-> SI frames through the channel map and the calibration (module docstring)."""

    def __init__(self, channels: ChannelMap, ref_sensitivity: np.ndarray,
                 ref_offset: np.ndarray, err_sensitivity: np.ndarray, err_offset: np.ndarray,
                 amplifier_gain: np.ndarray, current_gain: float,
                 output_limit_v: float) -> None:
        """Build the conversion; every array has one value per mapped channel.

        :raises ConfigError: for a zero sensitivity or gain, or a bad output range.
        """
        self.map = channels
        for name, arr in (('reference sensitivity', ref_sensitivity),
                          ('error sensitivity', err_sensitivity),
                          ('amplifier gain', amplifier_gain)):
            if not np.all(np.isfinite(arr)) or np.any(arr == 0):
                raise ConfigError(f'{name} must be finite and non-zero, got {arr.tolist()}')
        if not (current_gain > 0 and output_limit_v > 0):
            raise ConfigError('current gain and output range must be > 0')
        self.ref_sens, self.ref_off = ref_sensitivity, ref_offset
        self.err_sens, self.err_off = err_sensitivity, err_offset
        self.volts_per_newton = 1.0 / (current_gain * amplifier_gain)  # (J,)
        self.output_limit_v = float(output_limit_v)
        self._ref = list(channels.reference_inputs)
        self._err = list(channels.error_inputs)
        self._drv = list(channels.drive_outputs)
        self.clipped_samples = 0

    def inputs_to_signals(self, volts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, n_in) volts -> reference (N, I) and error (N, K) in SI units."""
        x = (volts[:, self._ref] - self.ref_off) / self.ref_sens
        e = (volts[:, self._err] - self.err_off) / self.err_sens
        return x, e

    def drive_to_volts(self, u: np.ndarray) -> np.ndarray:
        """(N, J) drive [N] -> (N, n_out) output volts, clipped to the output range."""
        v = u * self.volts_per_newton
        lim = self.output_limit_v
        over = np.abs(v) > lim
        if over.any():
            self.clipped_samples += int(over.sum())
            v = np.clip(v, -lim, lim)
        out = np.zeros((u.shape[0], self.map.num_outputs))
        out[:, self._drv] = v
        return out

    # -- the inverses: an ideal rig (loopback) --------------------------------------------
    def signals_to_inputs(self, x: np.ndarray, e: np.ndarray) -> np.ndarray:
        """Reference (N, I) and error (N, K) -> (N, n_in) volts of ideal sensors."""
        out = np.zeros((x.shape[0], self.map.num_inputs))
        out[:, self._ref] = x * self.ref_sens + self.ref_off
        out[:, self._err] = e * self.err_sens + self.err_off
        return out

    def volts_to_drive(self, volts: np.ndarray) -> np.ndarray:
        """(N, n_out) output volts -> (N, J) branch force [N] of ideal amplifiers."""
        return volts[:, self._drv] / self.volts_per_newton
