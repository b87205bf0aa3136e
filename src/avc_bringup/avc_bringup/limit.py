"""Physical limit of the overall attenuation at the error sensors s3/s4 (pure numpy, no rclpy).

The yardstick of every controller result ("ratio to the limit"): how far the broadband power of
the gearbox vibration at s3/s4 can be reduced at all when every mesh harmonic h f_m below a
cut-off is cancelled by the 2 actuators, the rest (sensor noise, the mesh orders above the
cut-off and above Nyquist that alias into the band between the orders) being left alone.

Method (:func:`harmonic_limit`):

1. The plant runs uncontrolled (u = 0, sensor noise of the given seed) for ``settle_s +
   window_s``; d is the last ``window_s`` trimmed to whole mesh periods
   (:func:`avc_bringup.spectra.steady_segment`).
2. The complex lines D_h (2,) of d are fitted jointly by least squares on the plant's own tacho
   reference cos/sin(2 pi h psi_n) (``GearboxPlant.reference``, unit gains): d = Re(D_h e^{i 2 pi
   h psi}) + rest. Forces synthesised from the same reference then refer to the same phase.
3. Linear limit: per harmonic the least-squares force U_h = -pinv(S_h) D_h with S_h the
   linearised discrete 2 x 2 path u -> s3/s4 at h f_m (``frf_discrete``, which has the one-sample
   delay of the strictly proper plant); e = d + sum_h Re(S_h U_h e^{i 2 pi h psi}) leaves
   (I - S_h pinv(S_h)) D_h of each line, nothing for an invertible S_h. The limit is
   10 log10(mean d^2 / mean e^2) [dB, positive = reduced].
4. Open-loop check (``simulate``): the forces u_n = sum_h Re(U_h e^{i 2 pi h psi_n}) are applied
   to a fresh plant of the same seed (same noise samples). The gear mesh is a linear
   *time-periodic* system (the mesh stiffness varies at f_m), so a force at h f_m also drives the
   lines (h +- k) f_m: the per-harmonic forces of step 3 give only ~5-12 dB at 500-1250 rpm
   (seed 0), far from the linear limit. The forces are therefore refined on the simulated plant
   by the harmonic-balance iteration U_h <- U_h - pinv(S_h) E_h (E_h the lines left in e), the
   fixed point that a converged per-harmonic (tacho-reference) controller reaches: every
   controlled line is zero (4-9 updates). Its attenuation (``converged``) is the limit on the
   simulated plant: within ~1.2 dB of the linear limit (either side) at 500-1250 rpm, but 4.6 dB
   below it at 1500 rpm with the 5 kHz cut-off, where the 121 N at 7 f_m = 4.9 kHz raise the
   off-order (aliased) mesh content.

The force limit ``GearboxParams.u_max`` is not a constraint of the optimum; ``saturated`` says
when the forces exceed it (the forces scale with the load torque: at 10 N m, 500 rpm, the 5 kHz
forces peak at 230 N and the clipped open-loop runs are meaningless).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from avc_bringup import spectra
from avc_bringup.bounded_forces import bounded_step
from gear_plant_sim.gearbox import GearboxParams, GearboxPlant
from gear_plant_sim.gearbox.linear import frf_discrete

#: Default cut-off as a fraction of fs (0.48 fs: the controller's, presets.GEARBOX_CUTOFF_HZ).
DEFAULT_CUTOFF_FRACTION = 0.48
#: The harmonic-balance iteration stops when every controlled line left in e is below this
#: fraction of the largest line of d.
CONVERGENCE_TOL = 1e-3
#: With a force bound the lines stay: the bounded iteration has converged once the forces move
#: by at most this fraction of their largest amplitude in one update.
FORCE_TOL = 1e-2
#: Samples per plant step (any partition gives the same samples).
FRAME = 1000


@dataclass(frozen=True)
class OpenLoopRun:
    """The plant driven open loop by fixed harmonic forces (same seed as the uncontrolled run).

    :param iterations: harmonic-balance updates applied to the linear LS forces (0: the linear
        forces themselves).
    :param converged: every controlled line left in e is below ``CONVERGENCE_TOL`` x the largest
        line of d, or, under a force bound, the forces moved by at most ``FORCE_TOL`` in the
        last update (False when the iterations ran out or the iteration stopped diverging).
    :param forces_n: per order, per actuator, the force amplitude |U_h,j| [N].
    :param max_force_n: the largest of ``forces_n`` [N]; ``max_force_order`` its order.
    :param peak_force_n: per actuator, max |u_n| of the applied force signal [N].
    :param saturated: the peak exceeds ``GearboxParams.u_max``: the plant clipped the forces
        and the clipping distortion spoils the run (a larger load needs more force).
    :param limit_db: per sensor (s3, s4), 10 log10(mean d^2 / mean e^2) [dB].
    :param limit_db_overall: the same with both sensors' power pooled [dB].
    :param residual_line_max: the largest controlled line left in e [m/s^2].
    :param contact_loss_fraction: fraction of the segment's samples not in front contact (gap or
        back contact); nonzero means the backlash nonlinearity was active.
    """

    iterations: int
    converged: bool
    forces_n: tuple[tuple[float, float], ...]
    max_force_n: float
    max_force_order: int
    peak_force_n: tuple[float, float]
    saturated: bool
    limit_db: tuple[float, float]
    limit_db_overall: float
    residual_line_max: float
    contact_loss_fraction: float

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready copy (plain floats, ints, lists)."""
        return _jsonable(dataclasses.asdict(self))


@dataclass(frozen=True)
class LimitResult:
    """Attenuation limit at one operating point (module docstring). dB: positive = reduced.

    :param rpm: motor speed; ``f_m_hz`` the mesh frequency [Hz]; ``fs`` the sample rate [Hz].
    :param cutoff_hz: the cut-off (orders h with h f_m < cutoff_hz), None when ``orders`` were
        given explicitly.
    :param load_torque_nm: the load torque T_l used [N m].
    :param orders: the controlled mesh orders h.
    :param limit_db: per sensor (s3, s4), linear limit [dB].
    :param limit_db_overall: linear limit with both sensors' power pooled [dB].
    :param limit_first3_db: per sensor, the linear limit when only the orders 1-3 are controlled.
    :param harmonic_power_fraction: per sensor, fraction of the power of d in the fitted lines
        of ``orders``.
    :param disturbance_rms: per sensor, rms of d over the segment [m/s^2].
    :param noise_limit_db: pooled limit if all but the sensor noise were cancelled,
        10 log10(mean d^2 / noise_std^2) (inf without noise).
    :param residual_rms: per sensor, rms of the linear residual [m/s^2] (compare noise_std: the
        rest is the mesh content above the cut-off and aliased from above Nyquist).
    :param forces_n: per order, per actuator, |U_h,j| of the linear LS force [N].
    :param max_force_n: the largest of ``forces_n`` [N]; ``max_force_order`` its order.
    :param path_condition: per order, condition number of S_h: large where both actuators
        drive one mode alike (278 at 13 f_m, 500 rpm), so the LS forces are large and nearly
        opposite and small model errors leave much of the line.
    :param peak_force_n: per actuator, max |u_n| of the linear LS force signal [N].
    :param saturated: that peak exceeds ``GearboxParams.u_max`` (the linear limit ignores the
        force limit; the open-loop runs are then clipped by the plant).
    :param line_amplitudes: per order, per sensor, Hann line amplitude of d [m/s^2]
        (:func:`avc_bringup.spectra.line_amplitude`, the convention of the controller tables).
    :param contact_loss_fraction: as in :class:`OpenLoopRun`, of the uncontrolled run.
    :param actuator_gain: the actuators' force constant relative to the design's.
    :param force_limit_n: the peak force bound of the forces [N] (None: unbounded).
    :param open_loop: the plant driven by the linear LS forces (None without ``simulate``).
    :param converged: the plant driven by the harmonic-balance forces (None without
        ``simulate`` or with ``iterations`` = 0).
    """

    rpm: float
    fs: float
    f_m_hz: float
    cutoff_hz: float | None
    load_torque_nm: float
    noise_std: float
    seed: int
    orders: tuple[int, ...]
    limit_db: tuple[float, float]
    limit_db_overall: float
    limit_first3_db: tuple[float, float]
    harmonic_power_fraction: tuple[float, float]
    disturbance_rms: tuple[float, float]
    noise_limit_db: float
    residual_rms: tuple[float, float]
    forces_n: tuple[tuple[float, float], ...]
    max_force_n: float
    max_force_order: int
    path_condition: tuple[float, ...]
    peak_force_n: tuple[float, float]
    saturated: bool
    line_amplitudes: tuple[tuple[float, float], ...]
    contact_loss_fraction: float
    actuator_gain: float = 1.0
    force_limit_n: float | None = None
    open_loop: OpenLoopRun | None = None
    converged: OpenLoopRun | None = None

    @property
    def simulated_limit_db(self) -> tuple[float, float] | None:
        """Per sensor, the open-loop attenuation of the linear LS forces on the plant [dB]."""
        return None if self.open_loop is None else self.open_loop.limit_db

    @property
    def converged_limit_db(self) -> tuple[float, float] | None:
        """Per sensor, the open-loop attenuation of the harmonic-balance forces [dB]."""
        return None if self.converged is None else self.converged.limit_db

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready copy (plain floats, ints, lists; inf as a string), with the two
        properties."""
        out = _jsonable(dataclasses.asdict(self))
        out['simulated_limit_db'] = _jsonable(self.simulated_limit_db)
        out['converged_limit_db'] = _jsonable(self.converged_limit_db)
        return out


def harmonic_limit(
    rpm: float,
    *,
    fs: float = 10000.0,
    cutoff_hz: float | None = None,
    load_torque: float | None = None,
    noise_std: float = 0.002,
    seed: int = 0,
    settle_s: float = 0.5,
    window_s: float = 1.0,
    orders: Sequence[int] | None = None,
    simulate: bool = True,
    iterations: int = 30,
    actuator_gain: float = 1.0,
    force_limit_n: float | None = None,
) -> LimitResult:
    """The attenuation limit at s3/s4 at ``rpm`` (module docstring); cached per argument set.

    :param rpm: motor speed (> 0).
    :param fs: sample rate [Hz].
    :param cutoff_hz: control every order h with h f_m < cutoff_hz (0 < cutoff_hz <= fs/2);
        default 0.48 fs. Not together with ``orders``.
    :param load_torque: load torque T_l [N m]; None = ``GearboxParams().T_l``.
    :param noise_std: sensor noise std [m/s^2] (the same samples in every run of one seed).
    :param seed: the plant's noise seed.
    :param settle_s: transient discarded before the analysis segment [s].
    :param window_s: analysis segment [s], trimmed to whole mesh periods.
    :param orders: explicit orders to control instead of the cut-off (each h f_m < fs/2).
    :param simulate: run the open-loop checks (linear forces, then the harmonic balance).
    :param iterations: the most harmonic-balance updates (0: none; stops once converged).
    :param actuator_gain: both actuators' force constant relative to the design's (0.3: the
        force-constant drop of ``bench/gearbox_changes.py``; -1: the leads swapped); the plant
        runs with it from the first sample and S_h is scaled by it.
    :param force_limit_n: None: the least-squares forces whatever they cost. A bound [N]: the
        forces minimise the residual lines with every actuator's peak |u| at most this
        (:func:`avc_bringup.bounded_forces.bounded_step`), in the linear limit and in every
        harmonic-balance update: the limit a controller can reach with that drive limit.
    :raises ValueError: for a non-positive rpm, a cut-off outside (0, fs/2] or below f_m, bad
        orders, a non-positive window, a zero or non-finite gain, or a non-positive bound.
    """
    rpm, fs = float(rpm), float(fs)
    if not (math.isfinite(rpm) and rpm > 0.0):
        raise ValueError(f'rpm must be a positive number, got {rpm}')
    if not (math.isfinite(fs) and fs > 0.0):
        raise ValueError(f'fs must be a positive number, got {fs}')
    params = GearboxParams() if load_torque is None else dataclasses.replace(
        GearboxParams(), T_l=float(load_torque))
    if not math.isfinite(params.T_l):
        raise ValueError(f'load_torque must be finite, got {load_torque}')
    f_m = params.mesh_frequency(rpm)
    if orders is not None:
        if cutoff_hz is not None:
            raise ValueError('give cutoff_hz or orders, not both')
        hs = tuple(sorted(int(h) for h in orders))
        if (not hs or hs[0] < 1 or len(set(hs)) != len(hs)
                or any(float(o) != int(o) for o in orders)):
            raise ValueError(f'orders must be distinct positive integers, got {tuple(orders)}')
        if hs[-1] * f_m >= fs / 2.0:
            raise ValueError(f'order {hs[-1]} x f_m = {hs[-1] * f_m:.1f} Hz is not below '
                             f'Nyquist ({fs / 2.0:.1f} Hz)')
        cut = None
    else:
        cut = DEFAULT_CUTOFF_FRACTION * fs if cutoff_hz is None else float(cutoff_hz)
        if not 0.0 < cut <= fs / 2.0:
            raise ValueError(f'cutoff_hz must be in (0, fs/2 = {fs / 2.0:.1f}] Hz, got {cut}')
        n_orders = math.ceil(cut / f_m) - 1  # h f_m < cut, strictly
        if n_orders < 1:
            raise ValueError(f'cutoff_hz {cut:.1f} Hz is not above the mesh frequency '
                             f'{f_m:.1f} Hz: no order to control')
        hs = tuple(range(1, n_orders + 1))
    if not (window_s > 0.0 and settle_s >= 0.0 and noise_std >= 0.0 and iterations >= 0):
        raise ValueError('window_s must be > 0; settle_s, noise_std and iterations >= 0')
    if not (math.isfinite(actuator_gain) and actuator_gain != 0.0):
        raise ValueError(f'actuator_gain must be a finite non-zero factor, got {actuator_gain}')
    if force_limit_n is not None and not (math.isfinite(force_limit_n) and force_limit_n > 0.0):
        raise ValueError(f'force_limit_n must be a positive force [N], got {force_limit_n}')
    return _harmonic_limit(rpm, fs, cut, params, float(noise_std), int(seed), float(settle_s),
                           float(window_s), hs, bool(simulate), int(iterations),
                           float(actuator_gain),
                           None if force_limit_n is None else float(force_limit_n))


@functools.lru_cache(maxsize=64)
def _harmonic_limit(rpm: float, fs: float, cutoff_hz: float | None, params: GearboxParams,
                    noise_std: float, seed: int, settle_s: float, window_s: float,
                    orders: tuple[int, ...], simulate: bool, iterations: int,
                    actuator_gain: float, force_limit: float | None) -> LimitResult:
    """:func:`harmonic_limit` on validated, normalised (hashable) arguments."""
    gain_steps = () if actuator_gain == 1.0 else ((0, actuator_gain),)

    def plant() -> GearboxPlant:
        return GearboxPlant(params, fs=fs, rpm=rpm, seed=seed, noise_std=noise_std,
                            harmonics=orders, reference_gain='unit',
                            actuator_gain_steps=gain_steps)

    def step(E: np.ndarray, U: np.ndarray) -> np.ndarray:
        """The next forces from the lines E left by U: least squares, bounded if asked."""
        if force_limit is None:
            return U - np.einsum('hjk,hk->hj', S_pinv, E)
        return bounded_step(S, E, U, h_arr, force_limit)

    n_total = round((settle_s + window_s) * fs)
    p0 = plant()
    f_m = p0.mesh_frequency
    ref = p0.reference(n_total)  # (n, 2H) [cos, sin] per order: the phase of every run
    d, contact_d = _run(p0, np.zeros((n_total, 2)))
    seg = spectra.steady_segment(n_total, fs, f_m, window_s)
    X, ds = ref[seg], d[seg]
    D = _fit_lines(X, ds)  # (H, K)
    h_arr = np.asarray(orders, dtype=float)
    S = actuator_gain * frf_discrete(p0.core.rm, fs, f_m * h_arr)[:, 2:4, :]
    S_pinv = np.linalg.pinv(S)  # (H, J, K)
    U = step(D, np.zeros((len(orders), S.shape[2]), dtype=complex))  # (H, J)
    fitted = X @ _real_coefficients(D)
    left = D + np.einsum('hkj,hj->hk', S, U)  # (I - S S^+) D: zero for an invertible S
    r = ds - fitted + X @ _real_coefficients(left)
    pd = np.mean(ds**2, axis=0)
    first3 = np.isin(orders, (1, 2, 3))
    r3 = ds - X @ _real_coefficients(np.where(first3[:, None], D - left, 0.0))
    forces = np.abs(U)
    h_max = int(np.argmax(forces.max(axis=1)))
    u_lin = X @ _real_coefficients(U)
    amps = spectra.line_amplitude(ds, f_m * np.asarray(orders, dtype=float), fs).reshape(-1, 2)
    with np.errstate(divide='ignore'):
        noise_db = float(10.0 * np.log10(pd.mean() / noise_std**2))
    result = LimitResult(
        rpm=rpm, fs=fs, f_m_hz=f_m, cutoff_hz=cutoff_hz, load_torque_nm=params.T_l,
        noise_std=noise_std, seed=seed, orders=orders,
        limit_db=_pair(_db(pd, np.mean(r**2, axis=0))),
        limit_db_overall=float(_db(pd.sum(), np.mean(r**2, axis=0).sum())),
        limit_first3_db=_pair(_db(pd, np.mean(r3**2, axis=0))),
        harmonic_power_fraction=_pair(np.mean(fitted**2, axis=0) / pd),
        disturbance_rms=_pair(np.sqrt(pd)), noise_limit_db=noise_db,
        residual_rms=_pair(np.sqrt(np.mean(r**2, axis=0))),
        forces_n=_pairs(forces), max_force_n=float(forces.max()),
        max_force_order=orders[h_max],
        path_condition=tuple(float(c) for c in np.linalg.cond(S)),
        peak_force_n=_pair(np.abs(u_lin).max(axis=0)),
        saturated=bool(np.abs(u_lin).max() > params.u_max),
        line_amplitudes=_pairs(amps),
        contact_loss_fraction=float(np.mean(contact_d[seg])),
        actuator_gain=actuator_gain, force_limit_n=force_limit,
    )
    if not simulate:
        return result
    line_tol = CONVERGENCE_TOL * float(np.abs(D).max())

    def drive(U: np.ndarray, it: int, prev: np.ndarray | None = None,
              ) -> tuple[OpenLoopRun, np.ndarray]:
        """Apply the fixed forces U (H, J) to a fresh plant; the run and its lines E (H, K).
        Converged: every line below the tolerance, or (bounded) U moved from ``prev`` by at
        most FORCE_TOL of its largest amplitude."""
        u = ref @ _real_coefficients(U)
        e, contact = _run(plant(), u)
        es = e[seg]
        E = _fit_lines(X, es)
        pe = np.mean(es**2, axis=0)
        f = np.abs(U)
        done = bool(np.abs(E).max() <= line_tol) or (
            force_limit is not None and prev is not None
            and float(np.abs(U - prev).max()) <= FORCE_TOL * float(f.max()))
        run = OpenLoopRun(
            iterations=it, converged=done, forces_n=_pairs(f),
            max_force_n=float(f.max()), max_force_order=orders[int(np.argmax(f.max(axis=1)))],
            peak_force_n=_pair(np.abs(u[seg]).max(axis=0)),
            saturated=bool(np.abs(u[seg]).max() > params.u_max), limit_db=_pair(_db(pd, pe)),
            limit_db_overall=float(_db(pd.sum(), pe.sum())),
            residual_line_max=float(np.abs(E).max()),
            contact_loss_fraction=float(np.mean(contact[seg])))
        return run, E

    open_loop, E = drive(U, 0)
    converged = None
    if iterations:
        run, it = open_loop, 0
        while not run.converged and it < iterations:
            U, prev = step(E, U), U
            it += 1
            nxt, E_next = drive(U, it, prev)
            if nxt.residual_line_max > 2.0 * run.residual_line_max:  # diverging: keep the last
                break
            run, E = nxt, E_next
        converged = run
    return dataclasses.replace(result, open_loop=open_loop, converged=converged)


def _run(plant: GearboxPlant, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Step the plant through u (n, 2): the error (n, 2) and a per-sample 'not in front
    contact' flag (n,)."""
    e, contact = [], []
    for a in range(0, len(u), FRAME):
        fr = plant.step(u[a:a + FRAME])
        e.append(fr.error)
        contact.append(fr.extras['contact'][:, 0] != 1.0)
    return np.concatenate(e), np.concatenate(contact)


def _fit_lines(X: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(H, K) complex lines A of x (n, K) on the reference X (n, 2H) [cos, sin per order]:
    x = Re(A_h e^{i theta_h}) + rest, by one joint least-squares fit."""
    c, *_ = np.linalg.lstsq(X, x, rcond=None)
    return c[0::2] - 1j * c[1::2]


def _real_coefficients(A: np.ndarray) -> np.ndarray:
    """(2H, C) cos/sin coefficients of the complex amplitudes A (H, C): X @ them is
    Re(A_h e^{i theta_h}) summed over h."""
    out = np.empty((2 * A.shape[0], A.shape[1]))
    out[0::2] = A.real
    out[1::2] = -A.imag
    return out


def _db(num: np.ndarray | float, den: np.ndarray | float) -> np.ndarray:
    """10 log10(num / den) (inf for den = 0)."""
    with np.errstate(divide='ignore'):
        return 10.0 * np.log10(np.asarray(num) / np.asarray(den))


def _pair(x: np.ndarray) -> tuple[float, float]:
    return float(x[0]), float(x[1])


def _pairs(x: np.ndarray) -> tuple[tuple[float, float], ...]:
    return tuple(_pair(row) for row in x)


def _jsonable(x: Any) -> Any:
    """Tuples to lists, numpy scalars to Python, non-finite floats to strings (strict JSON)."""
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    return x


__all__ = ['CONVERGENCE_TOL', 'DEFAULT_CUTOFF_FRACTION', 'LimitResult', 'OpenLoopRun',
           'harmonic_limit']
