"""The paper's FIR benchmark plant (Sec. 4.3, Eq. 18), multichannel and frame-based.

    x(n)  reference: A sin(2 pi f n / fs + phi) [+ harmonics] [+ broadband noise]   (I channels)
    d(n)  = sum_i P_ki * x_i (n)                                                     (K channels)
    e(n)  = d(n) + sum_j S_kj * u_j (n) [+ measurement noise]

The sign convention is the paper's Eqs. 15-17 (e = d + S*(y + v)); the controller subtracts.
P and S of Eq. 18 are 1 x 1 by default; any (K, I, Lp) and (K, J, Ls) banks may be given, and
the secondary path can change abruptly to other taps at a given sample (tracking tests).
Every signal can be injected instead of generated (x, d), so that a run can be compared sample
by sample with an independent implementation. All randomness comes from one seeded PCG64
Generator per stream, drawn per frame in (sample, channel) order, so that a run gives the same
samples for any frame partition.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from avc_common.fir import TapDelayLine, fir_apply
from gear_plant_sim.plant_core import PlantFrame

#: Eq. 18, primary path P(z) (taps 0..9).
P_EQ18 = np.array([0.001, 0.005, -0.005, 0.75, 0.5, -0.35, -0.4, 0.2, 0.4, -0.1])
#: Eq. 18, secondary path S(z) (taps 0..4).
S_EQ18 = np.array([0.01, 0.01, 0.9, -0.01, -0.75])


@dataclass
class FirBenchmarkConfig:
    """Parameters of the FIR benchmark plant.

    :param fs: sample rate [Hz] (paper: T = 0.0001 s).
    :param tone_hz: reference frequency f [Hz] (paper: 500).
    :param amplitude: reference magnitude A (paper: 1).
    :param phase: initial phase phi [rad] (paper: 0).
    :param harmonics: extra (order, relative amplitude) pairs added to the reference tone.
    :param ref_noise_std: std of white noise added to the reference source (broadband).
    :param meas_noise_std: std of white measurement noise added to e.
    :param primary: (K, I, Lp) primary path taps; default Eq. 18 as 1 x 1.
    :param secondary: (K, J, Ls) secondary path taps; default Eq. 18 as 1 x 1.
    :param change_at: sample index at which the secondary path becomes ``secondary_after``.
    :param secondary_after: (K, J, Ls2) taps in force from ``change_at`` on.
    :param seed: seed of the reference-noise and measurement-noise streams.
    """

    fs: float = 10_000.0
    tone_hz: float = 500.0
    amplitude: float = 1.0
    phase: float = 0.0
    harmonics: tuple[tuple[int, float], ...] = ()
    ref_noise_std: float = 0.0
    meas_noise_std: float = 0.0
    primary: np.ndarray = field(default_factory=lambda: P_EQ18.reshape(1, 1, -1))
    secondary: np.ndarray = field(default_factory=lambda: S_EQ18.reshape(1, 1, -1))
    change_at: int | None = None
    secondary_after: np.ndarray | None = None
    seed: int = 0

    def validate(self) -> None:
        """Raise ValueError naming the first inconsistent parameter."""
        if not self.fs > 0:
            raise ValueError(f'fs must be > 0 Hz, got {self.fs}')
        if not 0 <= self.tone_hz < self.fs / 2:
            raise ValueError(f'tone_hz must be in [0, fs/2) = [0, {self.fs / 2}), '
                             f'got {self.tone_hz}')
        for name in ('primary', 'secondary'):
            arr = np.asarray(getattr(self, name))
            if arr.ndim != 3 or not np.all(np.isfinite(arr)):
                raise ValueError(f'{name} must be a finite (K, I|J, L) array, '
                                 f'got shape {arr.shape}')
        if self.primary.shape[0] != self.secondary.shape[0]:
            raise ValueError('primary and secondary must have the same number of sensors K, got '
                             f'{self.primary.shape[0]} and {self.secondary.shape[0]}')
        after = self.secondary_after
        if self.change_at is not None and (
                after is None or np.shape(after)[:2] != np.shape(self.secondary)[:2]):
            raise ValueError('change_at needs secondary_after of shape (K, J, L)')
        if self.ref_noise_std < 0 or self.meas_noise_std < 0:
            raise ValueError('noise standard deviations must be >= 0')


class FirBenchmarkPlant:
    """Eq. 18 plant: e = P*x + S*u, with the reference x generated or injected."""

    def __init__(self, config: FirBenchmarkConfig | None = None, *,
                 reference: np.ndarray | None = None,
                 disturbance: np.ndarray | None = None) -> None:
        """Build the plant.

        :param config: plant parameters (defaults: the paper's benchmark).
        :param reference: optional injected (T, I) reference; replaces the generated one.
        :param disturbance: optional injected (T, K) disturbance d; replaces P*x.
        """
        self.config = cfg = config or FirBenchmarkConfig()
        cfg.primary = np.asarray(cfg.primary, dtype=float)
        cfg.secondary = np.asarray(cfg.secondary, dtype=float)
        if cfg.secondary_after is not None:
            cfg.secondary_after = np.asarray(cfg.secondary_after, dtype=float)
        cfg.validate()
        self.fs = cfg.fs
        self._k, self._i, _ = cfg.primary.shape
        self._j = cfg.secondary.shape[1]
        self._x_inj = None if reference is None else np.asarray(reference, dtype=float)
        self._d_inj = None if disturbance is None else np.asarray(disturbance, dtype=float)
        if self._x_inj is not None and self._x_inj.shape[1] != self._i:
            raise ValueError(f'injected reference must have I = {self._i} columns')
        if self._d_inj is not None and self._d_inj.shape[1] != self._k:
            raise ValueError(f'injected disturbance must have K = {self._k} columns')
        self.reset()

    # -- Plant protocol -------------------------------------------------------------------
    @property
    def num_references(self) -> int:
        return self._i

    @property
    def num_actuators(self) -> int:
        return self._j

    @property
    def num_errors(self) -> int:
        return self._k

    @property
    def sample_index(self) -> int:
        return self._n

    def reset(self) -> None:
        """Restart the run at sample 0 (same seed, same signals)."""
        cfg = self.config
        self._n = 0
        self._x_frame: np.ndarray | None = None
        ss = np.random.SeedSequence(cfg.seed)
        ref_seed, meas_seed = ss.spawn(2)
        self._ref_rng = np.random.Generator(np.random.PCG64(ref_seed))
        self._meas_rng = np.random.Generator(np.random.PCG64(meas_seed))
        self._x_line = TapDelayLine(self._i, cfg.primary.shape[2])
        ls = max(cfg.secondary.shape[2],
                 0 if cfg.secondary_after is None else cfg.secondary_after.shape[2])
        self._u_line = TapDelayLine(self._j, ls)
        self._s_now = self._pad(cfg.secondary, ls)
        self._s_after = None if cfg.secondary_after is None else self._pad(cfg.secondary_after, ls)

    def reference(self, n: int) -> np.ndarray:
        """The (n, I) reference of the next frame (the source x itself: exogenous)."""
        if self._x_frame is not None:
            raise RuntimeError('reference() called twice for one frame; call step() in between')
        start = self._n
        if self._x_inj is not None:
            x = self._injected(self._x_inj, start, n, 'reference')
        else:
            x = self._generate_reference(start, n)
        self._x_frame = x
        return x

    def step(self, u: np.ndarray) -> PlantFrame:
        """Advance len(u) samples under the (n, J) drive u; return e and d of the frame."""
        u = np.asarray(u, dtype=float)
        if u.ndim != 2 or u.shape[1] != self._j:
            raise ValueError(f'drive must have shape (n, {self._j}), got {u.shape}')
        n = len(u)
        x = self._x_frame if self._x_frame is not None else self.reference(n)
        if len(x) != n:
            raise ValueError(f'drive frame of {n} samples after a reference frame of {len(x)}')
        self._x_frame = None
        start = self._n
        x_win = self._x_line.push(x)
        if self._d_inj is not None:
            d = self._injected(self._d_inj, start, n, 'disturbance')
        else:
            d = fir_apply(x_win, self.config.primary)
        e = d + self._secondary_response(u, start)
        if self.config.meas_noise_std > 0:
            e = e + self.config.meas_noise_std * self._meas_rng.standard_normal((n, self._k))
        self._n = start + n
        return PlantFrame(error=e, disturbance=d)

    def secondary_path(self, taps: int) -> np.ndarray:
        """The secondary path in force now, truncated or zero-padded to ``taps``."""
        return self._pad(self._s_now, taps)

    # -- internals ------------------------------------------------------------------------
    def _secondary_response(self, u: np.ndarray, start: int) -> np.ndarray:
        u_win = self._u_line.push(u)
        change = self.config.change_at
        if change is None or self._s_after is None or start + len(u) <= change:
            return fir_apply(u_win, self._s_now)
        if start >= change:
            self._s_now = self._s_after
            return fir_apply(u_win, self._s_now)
        split = change - start  # the path changes inside this frame
        before = fir_apply(u_win[:split], self._s_now)
        self._s_now = self._s_after
        return np.concatenate((before, fir_apply(u_win[split:], self._s_now)))

    def _generate_reference(self, start: int, n: int) -> np.ndarray:
        cfg = self.config
        t = np.arange(start, start + n) / cfg.fs
        omega = 2.0 * np.pi * cfg.tone_hz
        x = cfg.amplitude * np.sin(omega * t + cfg.phase)
        for order, rel in cfg.harmonics:
            x = x + rel * cfg.amplitude * np.sin(order * (omega * t + cfg.phase))
        x = np.repeat(x[:, None], self._i, axis=1)
        if cfg.ref_noise_std > 0:
            x = x + cfg.ref_noise_std * self._ref_rng.standard_normal((n, self._i))
        return x

    @staticmethod
    def _injected(signal: np.ndarray, start: int, n: int, name: str) -> np.ndarray:
        if start + n > len(signal):
            raise ValueError(f'injected {name} has {len(signal)} samples; '
                             f'the run needs {start + n}')
        return signal[start:start + n]

    @staticmethod
    def _pad(h: np.ndarray, taps: int) -> np.ndarray:
        out = np.zeros(h.shape[:2] + (taps,))
        m = min(taps, h.shape[2])
        out[..., :m] = h[..., :m]
        return out
