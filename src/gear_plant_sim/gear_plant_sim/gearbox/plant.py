"""The simulated gearbox plant (SPEC.md v1), implementing ``gear_plant_sim.plant_core.Plant``.

Pure numpy/scipy. One frame of n samples = n R exact sub-steps (SPEC §7); outputs are point
samples at the *start* of each sample interval, so y[i] does not depend on u[i] (strictly proper).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..plant_core import PlantFrame
from .fe import FullModel, build_full_model
from .linear import frf_discrete
from .linear import secondary_path as _secondary_path
from .params import GearboxParams
from .reduction import ReducedModel, reduce_model
from .references import DelayedReference, tacho_reference
from .statespace import accel_rows, layout_of, sensor_rows
from .stepper import MatrixBank, Schedule, Stepper, augmented_maps


@dataclass(eq=False)
class Core:
    """The built model, shared by plants with the same (params, fs, R, n_tau)."""

    fm: FullModel
    rm: ReducedModel
    aug: list[np.ndarray]


@functools.lru_cache(maxsize=8)
def build_core(params: GearboxParams, fs: float, R: int, n_tau: int) -> Core:
    """Full model → Ritz reduction → exponential maps (cached; ~0.3 s at the baseline)."""
    fm = build_full_model(params)
    rm = reduce_model(fm)
    return Core(fm=fm, rm=rm, aug=augmented_maps(rm, 1.0 / (fs * R), n_tau))


# extras produced by ``step``: name -> number of columns
EXTRAS = {
    'sensors': 4,
    'accel': 4,
    'housing_disp': 4,
    'housing_disp_x': 4,
    'ring_disp': 4,
    'gear_disp': 4,
    'actuator_disp': 2,
    'mesh_deflection': 1,
    'mesh_force': 1,
    'contact': 1,
    'contact_starts': 1,
    'actuator_force': 2,
    'current': 2,
    'mesh_phase': 1,
}


def order_taper(f: np.ndarray, cutoff_hz: float | None, fade_hz: float) -> np.ndarray:
    """The tacho amplitude taper of the orders at f [Hz]: 1 up to cutoff - fade, a raised
    cosine down to 0 at the cut-off, 0 above (all ones without a cut-off)."""
    f = np.asarray(f, dtype=float)
    if cutoff_hz is None:
        return np.ones_like(f)
    if fade_hz <= 0.0:
        return (f < cutoff_hz).astype(float)
    t = np.clip((cutoff_hz - f) / fade_hz, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * t)


class GearboxPlant:
    """Gearbox plant: 2 actuators on the driven shaft, error sensors s3/s4 (SPEC §1).

    :param params: model parameters (SPEC §3).
    :param fs: sample rate [Hz].
    :param rpm: initial motor speed [rpm].
    :param seed: seed of the sensor-noise generator ``Generator(PCG64(seed))``.
    :param noise_std: sensor noise σ_n [m/s²] on s1..s4 (0 = none).
    :param reference: 'tacho' (cos/sin of h × mesh phase, I = 2 len(harmonics)) or 'accel'
        (s1, s2 delayed by ``reference_delay`` samples, I = 2).
    :param harmonics: mesh harmonics of the tacho reference.
    :param reference_gain: amplitudes a_h of the tacho harmonics: 'unit' (a_h = 1), 'inverse-s'
        (a_h = 1/σ_max(S(h f_m)) [N per m/s²], the largest singular value of the linearised
        2 × 2 error path at h f_m (SPEC §8), re-evaluated at every speed change), or a tuple of
        fixed amplitudes. A filtered-x LMS then adapts every harmonic at the same rate (the rate
        of harmonic h scales with a_h² σ²(S)): a per-harmonic step size from the design model.
    :param from_static: initial state (see ``reset``).
    :param R: sub-steps per sample (SPEC §7: 4).
    :param n_tau: switch-time quantisation levels per sub-step (SPEC §7: 16).
    :param reference_delay: delay of the 'accel' reference [samples]; None = one frame.
    :param track_disturbance: also step a u = 0 twin, so ``PlantFrame.disturbance`` is the
        uncontrolled error (doubles the cost of ``step``).
    :param psi0: initial mesh phase [cycles].
    :param sample_products: step whole samples with one cached product of the R sub-step maps
        while no contact event occurs (same result up to rounding, ~2× faster); None = on when
        R > 1 and R n_tau ≤ 128.
    :param actuator_gain_steps: changes of the actuators' force constant during the run:
        (sample index, factor) pairs, factor one number for both GMAs or one per GMA. From that
        sample on the blocked force of GMA j is factor_j · sat(u_j) (before the lag), i.e. the
        GMA's current-to-force gain k_eq d33 N is scaled by factor_j (a drifting d33, a lost
        prestress; −1: the coil leads swapped) while the commanded current and its limit stay.
        Applied per sample, so the run does not depend on the frame partition; ``reset``
        restarts the schedule (factor 1 before the first step).
    :param order_cutoff_hz: the tacho amplitude of harmonic h is multiplied by a taper of
        h f_m: 1 up to ``order_cutoff_hz - order_fade_hz``, a raised cosine down to 0 at
        ``order_cutoff_hz``, 0 above (None: no taper). A controller whose reference amplitude
        is an order's weight (the Newton step of anc_controller) then fades the control of an
        order that crosses the cut-off during a speed change in or out with it.
    :param order_fade_hz: width of the taper's raised-cosine band [Hz].
    :param reference_fade: when the tacho amplitudes change (a speed change: taper,
        'inverse-s'), they move linearly from the old to the new values over this many samples
        (0: at once), so that no amplitude, and no control of a fading order, steps.
    :param alias_orders: mesh orders appended to the tacho reference after ``harmonics`` as
        model-only channels (a controller holds their W at zero: ``passive_refs``): sampled at
        fs, cos/sin(2π h ψ) of an order above fs/2 is its alias, so a Q(z) with these channels
        predicts the aliases in the error, which the orders of ``harmonics`` cannot. Amplitude
        1 while h f_m is in (fs/2, ``alias_max_hz``], else 0 (moved by ``reference_fade``).
    :param alias_max_hz: the highest order frequency whose alias is modelled [Hz].
    :param speed_ramps: linear speed ramps (start sample, end sample, rpm at the end): the
        speed goes linearly (in rpm) from the speed at the start sample to the end rpm, with
        the mesh phase integrated exactly (quadratic within the ramp); sorted, not overlapping.
        The speed-dependent amplitudes follow frame by frame (at each frame's first sample).

    Extras of every frame (arrays of n rows): 'sensors' (4: s1..s4 as sampled, with noise),
    'accel' (4: unfiltered housing y accelerations), 'housing_disp' (4: housing y of S1R, S1B,
    S2R, S2B [m]), 'housing_disp_x' (4), 'ring_disp' (4: bearing inner-ring centre y), 'gear_disp'
    (4: x1, y1, x2, y2), 'actuator_disp' (2: along n), 'mesh_deflection' (1: Λ), 'mesh_force'
    (1: F_m [N]), 'contact' (1: 0 gap, 1 front, 2 back), 'contact_starts' (1: contact starts in
    the sample interval, counted per sub-step), 'actuator_force' (2: F_a [N]), 'current'
    (2: sat(u)/(k_eq d33 N) [A]), 'mesh_phase' (1: frac ψ).
    """

    num_actuators = 2
    num_errors = 2

    def __init__(
        self,
        params: GearboxParams | None = None,
        fs: float = 10000.0,
        rpm: float = 500.0,
        seed: int = 0,
        noise_std: float = 0.0,
        reference: str = 'tacho',
        harmonics: tuple[int, ...] = (1, 2, 3),
        reference_gain: str | tuple[float, ...] = 'unit',
        from_static: bool = True,
        R: int = 4,
        n_tau: int = 16,
        reference_delay: int | None = None,
        track_disturbance: bool = False,
        psi0: float = 0.0,
        sample_products: bool | None = None,
        actuator_gain_steps: Sequence[tuple[int, float | Sequence[float]]] = (),
        order_cutoff_hz: float | None = None,
        order_fade_hz: float = 0.0,
        reference_fade: int = 0,
        speed_ramps: Sequence[tuple[int, int, float]] = (),
        alias_orders: tuple[int, ...] = (),
        alias_max_hz: float = 6500.0,
    ) -> None:
        self.params = GearboxParams() if params is None else params
        if reference not in ('tacho', 'accel'):
            raise ValueError(f'unknown reference {reference!r}')
        self.fs = float(fs)
        self.R = int(R)
        self.n_tau = int(n_tau)
        self.seed = seed
        self.noise_std = float(noise_std)
        self.reference_kind = reference
        self.harmonics = tuple(int(h) for h in harmonics)
        self.alias_orders = tuple(int(h) for h in alias_orders)
        if any(h < 1 for h in self.alias_orders) or not fs / 2 < alias_max_hz:
            raise ValueError(f'alias_orders must be >= 1 and alias_max_hz > fs/2 = {fs / 2:g} '
                             f'Hz, got {alias_orders!r}, {alias_max_hz!r}')
        self.alias_max_hz = float(alias_max_hz)
        if isinstance(reference_gain, str):
            if reference_gain not in ('unit', 'inverse-s'):
                raise ValueError(f'unknown reference_gain {reference_gain!r}')
        else:
            reference_gain = tuple(float(a) for a in reference_gain)
            if len(reference_gain) != len(self.harmonics):
                raise ValueError('reference_gain needs one amplitude per harmonic')
        self.reference_gain = reference_gain
        self._ref_gains: np.ndarray | None = None
        self.track_disturbance = track_disturbance
        self.psi0 = float(psi0)
        self._rpm0 = float(rpm)
        self.core = build_core(self.params, self.fs, self.R, self.n_tau)
        rm = self.core.rm
        p = self.params
        self._T_l = p.T_l
        # plain floats for the per-frame work
        self._u_max = p.u_max
        self._inv_gain = 1.0 / p.current_gain if p.current_gain else 0.0
        self._delta, self._k_s, self._k_d, self._c_m = p.delta, p.k_s, p.k_d, p.c_m
        self._damp_in_gap = p.damp_in_gap
        self._eps = p.eps
        self.bank = MatrixBank(rm, 1.0 / (self.fs * self.R), self.n_tau, p.T_l, self.core.aug)
        self.stepper = Stepper(self.bank, self.R, self._eps, p.delta)
        self._lay = layout_of(rm)
        self._Cout, self._cols = self._output_rows()
        if sample_products is None:
            # bounded cache: at most ~4 R (n_tau + 1) + 3 distinct sample products
            sample_products = self.R > 1 and self.R * self.n_tau <= 128
        self.sample_products = bool(sample_products)
        W = self.bank.nz + self.R - 1
        self._Cout_w = np.zeros((W, self._Cout.shape[1]))
        self._Cout_w[: self.bank.nz] = self._Cout
        self._delayed = DelayedReference(2, reference_delay)
        self._buffers: dict[int, np.ndarray] = {}
        self._gain_steps = self._gain_schedule(actuator_gain_steps)
        if order_cutoff_hz is not None and not 0.0 < order_cutoff_hz <= fs / 2:
            raise ValueError(f'order_cutoff_hz must be in (0, fs/2 = {fs / 2:g}] Hz, got '
                             f'{order_cutoff_hz!r}')
        if not 0.0 <= order_fade_hz <= (order_cutoff_hz or 0.0) or int(reference_fade) < 0:
            raise ValueError('order_fade_hz must be in [0, order_cutoff_hz] and reference_fade '
                             f'>= 0, got {order_fade_hz!r}, {reference_fade!r}')
        self.order_cutoff_hz = None if order_cutoff_hz is None else float(order_cutoff_hz)
        self.order_fade_hz = float(order_fade_hz)
        self.reference_fade = int(reference_fade)
        self._ramps = self._ramp_schedule(speed_ramps)
        self.reset(from_static)

    # ------------------------------------------------------------------ Plant protocol
    @property
    def num_references(self) -> int:
        if self.reference_kind != 'tacho':
            return 2
        return 2 * (len(self.harmonics) + len(self.alias_orders))

    @property
    def sample_index(self) -> int:
        return self._n

    @property
    def rpm(self) -> float:
        return self._rpm

    @property
    def mesh_frequency(self) -> float:
        """Current mesh frequency f_m = Z rpm/60 [Hz]."""
        return self.params.mesh_frequency(self._rpm)

    @property
    def load(self) -> float:
        return self._T_l

    def reference(self, n: int) -> np.ndarray:
        """(n, I) reference of the next frame (tacho: exogenous phase; accel: delayed s1/s2)."""
        if self.reference_kind == 'tacho':
            return tacho_reference(
                self._phase(self._n * self.R + self.R * np.arange(n)),
                self.harmonics + self.alias_orders,
                self._frame_gains(n),
            )
        return self._delayed.get(n)

    def step(self, u: np.ndarray) -> PlantFrame:
        """Advance one frame under the (n, 2) commanded branch blocked forces u [N] (SPEC §3.6)."""
        u = np.asarray(u, dtype=float)
        if u.ndim == 1:
            u = u.reshape(-1, 2)
        n = u.shape[0]
        u_max = self._u_max
        u_sat = np.minimum(np.maximum(u, -u_max), u_max)
        force = self._apply_gain(u_sat)
        k0 = self._n * self.R
        # the mesh phase at the n R + 1 sub-step boundaries
        c = self._phase(np.arange(k0, k0 + n * self.R + 1))
        sch = self.stepper.schedule(c)
        out = self._advance('_z', force, sch)
        noise = None
        if self.noise_std > 0.0:
            noise = self.noise_std * self._rng.standard_normal((n, 4))
            out['sensors'] = out['sensors'] + noise
        dist = None
        if self.track_disturbance:
            d = self._advance('_zd', np.zeros_like(u_sat), sch)['sensors']
            if noise is not None:
                d = d + noise
            dist = d[:, 2:4]
        out['current'] = u_sat * self._inv_gain
        if not self._lay.n_fa:
            out['actuator_force'] = force.copy()
        self._n += n
        self._advance_gain(self._n)  # a step at the next sample is in force from now on
        if self._ramps:
            self._sync_speed()
        if self.reference_kind == 'accel':
            self._delayed.push(out['sensors'][:, 0:2])
        return PlantFrame(error=out['sensors'][:, 2:4].copy(), disturbance=dist, extras=out)

    def secondary_path(self, taps: int, at_sample: int | None = None) -> np.ndarray:
        """(K=2, J=2, taps) linearised S (SPEC §8): u1, u2 → s3, s4; tap 0 is exactly 0.

        Column j is scaled by the actuator gain factor (``actuator_gain_steps``) in force at
        sample ``at_sample`` (default: the next sample): the path from the command u to the
        error sensors then.
        """
        s = _secondary_path(self.core.rm, self.fs, taps, outputs=(2, 3))
        gain = self.actuator_gain if at_sample is None else self.actuator_gain_at(at_sample)
        return s if np.all(gain == 1.0) else s * gain[None, :, None]

    @property
    def actuator_gain(self) -> np.ndarray:
        """(2,) factors on the GMAs' force constant in force at the next sample."""
        return self._gain.copy()

    def actuator_gain_at(self, sample: int) -> np.ndarray:
        """(2,) factors on the GMAs' force constant in force at ``sample`` (of the schedule)."""
        gain = np.ones(self.num_actuators)
        for k, g in self._gain_steps:
            if k > sample:
                break
            gain = g.copy()
        return gain

    @property
    def actuator_gain_steps(self) -> tuple[tuple[int, tuple[float, float]], ...]:
        """The schedule of ``actuator_gain_steps``: sorted (sample, (factor_1, factor_2))."""
        return tuple((k, (float(g[0]), float(g[1]))) for k, g in self._gain_steps)

    # ------------------------------------------------------------------ operating commands
    def reset(self, from_static: bool = True) -> None:
        """Restart the run at sample 0 (SPEC §6) with the constructor's speed, load (params.T_l),
        initial phase and noise seed.

        from_static=True: the loaded static equilibrium with the mean stiffness in front
        contact, K̄ q0 = f0 + k̄ δ g. False: all deviations zero (teeth centred in the backlash).
        """
        self._n = 0
        self._rpm = self._rpm0
        if self._T_l != self.params.T_l:
            self.set_load(self.params.T_l)
        self._fm_h = self.params.mesh_frequency(self._rpm) / (self.fs * self.R)
        self._segments(0, self.psi0, self._fm_h)
        self._check_speed()
        self._gains_from = self._gains_to = None
        self._fade_k0 = 0
        self._update_reference_gains()
        if self._ramps:
            self._sync_speed()
        self._rng = np.random.Generator(np.random.PCG64(self.seed))
        self._z = self._initial_state(from_static)
        self._zd = self._z.copy()
        self._delayed.reset()
        self._gain = np.ones(self.num_actuators)
        self._gain_next = 0  # index of the next actuator gain step
        self._advance_gain(0)

    def set_speed(self, rpm: float) -> None:
        """Change the motor speed from the next frame on; the mesh phase stays continuous."""
        K = self._n * self.R
        self._rpm = float(rpm)
        self._fm_h = self.params.mesh_frequency(self._rpm) / (self.fs * self.R)
        self._check_speed()
        self._segments(K, float(self._phase(np.array([K]))[0]), self._fm_h)
        self._update_reference_gains()

    @property
    def reference_gains(self) -> np.ndarray:
        """The current tacho amplitudes a_h (one per harmonic, then one per alias order)."""
        if self._ref_gains is None:
            return np.ones(len(self.harmonics) + len(self.alias_orders))
        return self._ref_gains.copy()

    def set_load(self, T_l: float) -> None:
        """Change the load torque from the next frame on (the equilibrium is not recomputed)."""
        self._T_l = float(T_l)
        self.bank.set_load(self._T_l)
        self.stepper.clear_cache()

    # ------------------------------------------------------------------ internals
    def _gain_schedule(
        self, steps: Sequence[tuple[int, float | Sequence[float]]]
    ) -> list[tuple[int, np.ndarray]]:
        """Validated, sorted (sample, (J,) factors) pairs of ``actuator_gain_steps``."""
        out = []
        for item in steps:
            try:
                k, factor = item
            except (TypeError, ValueError):
                raise ValueError(
                    f'actuator_gain_steps: each step is (sample, factor), got {item!r}'
                ) from None
            if isinstance(k, float) and not k.is_integer():
                raise ValueError(f'actuator_gain_steps: sample index {k!r} is not an integer')
            g = np.broadcast_to(np.asarray(factor, dtype=float), (self.num_actuators,)).copy()
            if int(k) < 0 or not np.all(np.isfinite(g)):
                raise ValueError(f'actuator_gain_steps: bad step {item!r} (sample >= 0, finite '
                                 'factor)')
            out.append((int(k), g))
        out.sort(key=lambda step: step[0])  # stable: of two steps at one sample the later wins
        return out

    def _advance_gain(self, k: int) -> None:
        """Put the gain steps at samples <= k into force."""
        steps = self._gain_steps
        while self._gain_next < len(steps) and steps[self._gain_next][0] <= k:
            self._gain = steps[self._gain_next][1].copy()
            self._gain_next += 1

    def _apply_gain(self, u_sat: np.ndarray) -> np.ndarray:
        """The blocked forces factor · sat(u) of the frame's samples (u_sat itself while every
        factor is 1 and no step falls in the frame: bitwise the unscaled run). The steps at
        samples <= the frame's first are already in force (``reset``, end of ``step``)."""
        n = len(u_sat)
        steps, a = self._gain_steps, self._n
        inside = self._gain_next < len(steps) and steps[self._gain_next][0] < a + n
        if not inside:
            return u_sat if np.all(self._gain == 1.0) else u_sat * self._gain
        g = np.empty_like(u_sat)
        i = 0
        while self._gain_next < len(steps) and steps[self._gain_next][0] < a + n:
            k = steps[self._gain_next][0] - a
            g[i:k] = self._gain
            i = max(i, k)
            self._advance_gain(a + k)
        g[i:] = self._gain
        return u_sat * g

    def _update_reference_gains(self) -> None:
        """The tacho amplitudes at the current speed (reference_gain times the order taper);
        with ``reference_fade`` a change starts a fade from the amplitudes in force now."""
        g = self.reference_gain
        f = self.mesh_frequency * np.asarray(self.harmonics, dtype=float)
        if isinstance(g, tuple):
            gains = np.asarray(g, dtype=float)
        elif g == 'inverse-s':
            S = frf_discrete(self.core.rm, self.fs, f)[:, 2:4, :]  # (H, K=2, J=2)
            gains = 1.0 / np.linalg.svd(S, compute_uv=False)[:, 0]
        else:
            gains = None
        if self.order_cutoff_hz is not None:
            gains = (np.ones(len(f)) if gains is None else gains) * self.order_taper(f)
        if self.alias_orders:
            fa = self.mesh_frequency * np.asarray(self.alias_orders, dtype=float)
            live = (fa > self.fs / 2) & (fa <= self.alias_max_hz)
            gains = np.concatenate([np.ones(len(f)) if gains is None else gains,
                                    live.astype(float)])
        old = self._ref_gains
        if self.reference_fade and old is not None and gains is not None and self._n > 0:
            now = self._frame_gains(1)
            self._gains_from = (now if now.ndim == 1 else now[0]).copy()
            self._fade_k0 = self._n
        self._ref_gains = gains

    def order_taper(self, f: np.ndarray) -> np.ndarray:
        """The cut-off taper of this plant at f [Hz] (:func:`order_taper`)."""
        return order_taper(f, self.order_cutoff_hz, self.order_fade_hz)

    def _check_speed(self) -> None:
        if not 0.0 <= self._fm_h < self.params.max_phase_step:
            raise ValueError(
                f'rpm {self._rpm}: f_m/(fs R) = {self._fm_h:.3f} outside '
                f'[0, {self.params.max_phase_step:.3f})'
            )

    def _phase(self, k: np.ndarray) -> np.ndarray:
        """Accumulated mesh phase [cycles] at the sub-step indices k (float64, exact formula):
        c = c_a + f_a (k − k_a) + a (k − k_a)^2 / 2 on the segment (k_a, c_a, f_a, a) that holds
        k (a = 0 at constant speed; a new segment at every speed change and ramp end)."""
        seg = self._seg
        i = np.searchsorted(seg[0], k, side='right') - 1 if len(seg[0]) > 1 else 0
        dk = (k - seg[0][i]).astype(np.float64)
        c = seg[1][i] + seg[2][i] * dk
        if self._ramps:
            c = c + 0.5 * seg[3][i] * dk * dk
        return c

    def _segments(self, K: int, c_K: float, f_K: float) -> None:
        """The phase segments from sub-step K on: constant f_K, then the ramps after K."""
        segs = [(K, c_K, f_K, 0.0)]
        for ks, ke, f1 in self._ramps:
            if ke <= K:
                continue
            s0 = max(ks, K)
            k_l, c_l, f_l, a_l = segs[-1]
            dk = s0 - k_l
            c0, f0 = c_l + f_l * dk + 0.5 * a_l * dk * dk, f_l + a_l * dk
            a = (f1 - f0) / (ke - s0)
            if s0 == k_l:
                segs[-1] = (s0, c0, f0, a)
            else:
                segs.append((s0, c0, f0, a))
            de = ke - s0
            segs.append((ke, c0 + f0 * de + 0.5 * a * de * de, f1, 0.0))
        self._seg = (np.array([s[0] for s in segs], dtype=np.int64),
                     *(np.array([s[m] for s in segs]) for m in (1, 2, 3)))

    def _ramp_schedule(self, ramps: Sequence[tuple[int, int, float]]
                       ) -> list[tuple[int, int, float]]:
        """Validated ramps as (start, end) sub-steps and the end's f_m h per sub-step."""
        out: list[tuple[int, int, float]] = []
        last = -1
        for item in ramps:
            try:
                k0, k1, rpm = item
            except (TypeError, ValueError):
                raise ValueError(f'speed_ramps: each ramp is (start sample, end sample, rpm), '
                                 f'got {item!r}') from None
            if not (int(k0) == k0 and int(k1) == k1 and 0 <= k0 < k1 and k0 >= last):
                raise ValueError(f'speed_ramps: bad ramp {item!r} (integer samples, start < end, '
                                 'sorted, not overlapping)')
            f1 = self.params.mesh_frequency(float(rpm)) / (self.fs * self.R)
            if not (float(rpm) > 0 and 0.0 <= f1 < self.params.max_phase_step):
                raise ValueError(f'speed_ramps: rpm {rpm!r} outside the model\'s range')
            out.append((int(k0) * self.R, int(k1) * self.R, f1))
            last = int(k1)
        return out

    def _sync_speed(self) -> None:
        """With ramps: the speed at the next sample (the frame's first) becomes the speed of
        the speed-dependent quantities (rpm, f_m, the tacho amplitudes)."""
        K = self._n * self.R
        seg = self._seg
        i = int(np.searchsorted(seg[0], K, side='right') - 1)
        f = float(seg[2][i] + seg[3][i] * (K - seg[0][i]))
        if f != self._fm_h:
            self._fm_h = f
            self._rpm = f * self.fs * self.R / self.params.mesh_frequency(1.0)
            self._update_reference_gains()

    def _frame_gains(self, n: int) -> np.ndarray | None:
        """The tacho amplitudes of the frame's n samples: (H,), or (n, H) while a fade from
        the old to the new amplitudes runs (``reference_fade``)."""
        if self._gains_from is None:
            return self._ref_gains
        t = (self._n - self._fade_k0 + 1 + np.arange(n)) / self.reference_fade
        if t[0] >= 1.0:
            self._gains_from = None
            return self._ref_gains
        t = np.minimum(t, 1.0)[:, None]
        return self._gains_from + t * (self._ref_gains - self._gains_from)

    def _initial_state(self, from_static: bool) -> np.ndarray:
        rm = self.core.rm
        p = self.params
        lay = self._lay
        z = np.zeros(self.bank.nz)
        z[lay.ns + 2] = 1.0
        if from_static:
            Kbar = rm.K_s + p.k_mean * np.outer(rm.g, rm.g)
            f = -self._T_l * rm.e_load + p.k_mean * p.delta * rm.g
            eta0 = np.linalg.solve(Kbar, f)
            z[lay.eta] = eta0
            a0 = rm.Ka @ eta0
            for ch in range(lay.n_ch):  # AA filter at its steady state for the input a0
                base = lay.aa0 + ch * lay.n_aa_per_ch
                z[base : base + lay.n_aa_per_ch : 2] = a0[ch]
        z[-1] = rm.g @ z[lay.eta]
        return z

    def _output_rows(self) -> tuple[np.ndarray, dict[str, slice]]:
        rm = self.core.rm
        fm = rm.fm
        lay = self._lay
        nz = self.bank.nz
        blocks: list[tuple[str, np.ndarray]] = []

        def disp(dofs: np.ndarray) -> np.ndarray:
            C = np.zeros((len(dofs), nz))
            C[:, lay.eta] = rm.rows(dofs)
            return C

        def pad(C: np.ndarray) -> np.ndarray:
            out = np.zeros((C.shape[0], nz))
            out[:, : C.shape[1]] = C
            return out

        blocks.append(('sensors', pad(sensor_rows(rm))))
        blocks.append(('accel', pad(accel_rows(rm))))
        blocks.append(('housing_disp', disp(fm.housing_y)))
        blocks.append(('housing_disp_x', disp(fm.housing_x)))
        blocks.append(('ring_disp', disp(fm.ring_y)))
        blocks.append(('gear_disp', disp(fm.gear_xy)))
        n = np.array([np.sin(fm.p.alpha), np.cos(fm.p.alpha)])
        act = np.zeros((2, nz))
        for j in range(2):
            act[j, lay.eta] = n @ rm.rows(fm.act_xy[j])
        blocks.append(('actuator_disp', act))
        ld = np.zeros((1, nz))
        ld[0, lay.eta_dot] = rm.g
        blocks.append(('_lambda_dot', ld))
        if lay.n_fa:
            fa = np.zeros((2, nz))
            fa[:, lay.fa] = np.eye(2)
            blocks.append(('actuator_force', fa))
        cols: dict[str, slice] = {}
        i = 0
        for name, C in blocks:
            cols[name] = slice(i, i + C.shape[0])
            i += C.shape[0]
        return np.ascontiguousarray(np.vstack([C for _, C in blocks]).T), cols

    def _advance(self, attr: str, u_sat: np.ndarray, sch: Schedule) -> dict[str, np.ndarray]:
        """Step the state ``attr`` over the frame; outputs from one padded matmul (see below)."""
        n = len(u_sat)
        nz = self.bank.nz
        starts = np.empty(n, dtype=np.int64)
        # rows padded to a multiple of 8: the output product then runs the same BLAS kernel for
        # every row, whatever the frame length (bitwise frame-partition invariance, check D1)
        n_pad = -(-n // 8) * 8
        if self.sample_products:
            hist = self._buffers.get(n)
            if hist is None:  # rows > n stay zero; row n is cleared after use
                hist = self._buffers[n] = np.zeros(
                    (n_pad + 8 if n_pad == n else n_pad, nz + self.R - 1)
                )
                if len(self._buffers) > 16:
                    self._buffers.pop(next(iter(self._buffers)))
            hist[0, :nz] = getattr(self, attr)
            self.stepper.run_samples(hist, u_sat, sch, starts)
            z = hist[n, :nz].copy()
            hist[n] = 0.0
            Y = (hist[:n_pad] @ self._Cout_w)[:n]
        else:
            hist = np.zeros((n_pad, nz))
            z = self.stepper.run(getattr(self, attr).copy(), u_sat, sch, hist, starts)
            Y = (hist @ self._Cout)[:n]
        setattr(self, attr, z)
        out = {name: Y[:, sl] for name, sl in self._cols.items()}
        lam = hist[:n, nz - 1 : nz].copy()
        lam_dot = out.pop('_lambda_dot')
        d = self._delta
        G = lam - np.minimum(np.maximum(lam, -d), d)  # dead zone G(Λ), SPEC §3.5 Eq. 2
        sgn = np.sign(G)  # +1 front, 0 gap, −1 back
        k = np.where(sch.dbl, self._k_d, self._k_s)[:, None]
        damp = lam_dot if self._damp_in_gap else lam_dot * np.abs(sgn)
        out['mesh_deflection'] = lam
        out['mesh_force'] = k * G + self._c_m * damp  # SPEC §3.5 Eq. 3
        out['contact'] = sgn % 3.0  # 0 gap, 1 front, 2 back
        out['contact_starts'] = starts.astype(float)[:, None]
        out['mesh_phase'] = sch.frac[:, None]
        return out
