"""Linearised secondary and feedback paths (SPEC §8) and FRFs (checks B6, E1–E9).

S_ij(z) is the path from u_j [N] to the sampled sensor accelerations [m/s²] on the front-contact
model with k = k̄ (and c_m), with ZOH on u, the actuator lag and the AA filter:

    Φ = expm(A T),  Γ = ∫₀ᵀ expm(A s) ds B_u,  h[0] = 0,  h[n] = C Φ^{n−1} Γ  (n ≥ 1).

h[0] is exactly 0: y[i] is sampled at the start of the interval over which u[i] is held.
"""

from __future__ import annotations

import functools

import numpy as np
import scipy.linalg as sla

from .fe import FullModel
from .reduction import ReducedModel
from .statespace import continuous_matrices, layout_of, sensor_rows


def discrete_model(
    rm: ReducedModel, fs: float, k: float | None = None, contact: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Φ, Γ, C) of the ZOH discretisation at fs; C = the 4 sensor rows (s1..s4)."""
    p = rm.fm.p
    k = p.k_mean if k is None else k
    A, B = continuous_matrices(rm, k, p.c_m if (contact or p.damp_in_gap) else 0.0, 1.0)
    ns = layout_of(rm).ns
    aug = np.zeros((ns + 2, ns + 2))
    aug[:ns, :ns] = A
    aug[:ns, ns:] = B[:, 0:2]
    E = sla.expm(aug / fs)
    return E[:ns, :ns], E[:ns, ns:], sensor_rows(rm)


@functools.lru_cache(maxsize=16)
def _impulse(rm: ReducedModel, fs: float, taps: int, k: float | None) -> np.ndarray:
    Phi, Gam, C = discrete_model(rm, fs, k)
    h = np.zeros((4, 2, taps))
    X = Gam
    for n in range(1, taps):
        h[:, :, n] = C @ X
        X = Phi @ X
    return h


def impulse_response(rm: ReducedModel, fs: float, taps: int, k: float | None = None) -> np.ndarray:
    """(4 sensors, 2 actuators, taps) linearised impulse responses h[n] (h[0] = 0)."""
    return _impulse(rm, fs, int(taps), k).copy()


def secondary_path(
    rm: ReducedModel, fs: float, taps: int, outputs: tuple[int, ...] = (2, 3)
) -> np.ndarray:
    """(K, 2, taps) FIR secondary path to the sensors ``outputs`` (default s3, s4)."""
    return impulse_response(rm, fs, taps)[list(outputs)]


def frf_discrete(rm: ReducedModel, fs: float, f: np.ndarray, k: float | None = None) -> np.ndarray:
    """(len(f), 4, 2) exact discrete-time FRF S(e^{jωT}) = C (e^{jωT} I − Φ)⁻¹ Γ."""
    Phi, Gam, C = discrete_model(rm, fs, k)
    eye = np.eye(Phi.shape[0])
    out = np.empty((len(f), 4, 2), dtype=complex)
    for i, fi in enumerate(np.atleast_1d(f)):
        zf = np.exp(2j * np.pi * fi / fs)
        out[i] = C @ np.linalg.solve(zf * eye - Phi, Gam)
    return out


def frf_fir(h: np.ndarray, f: np.ndarray, fs: float) -> np.ndarray:
    """(len(f), K, J) frequency response of FIR taps h (K, J, L)."""
    n = np.arange(h.shape[-1])
    w = np.exp(-2j * np.pi * np.outer(np.atleast_1d(f), n) / fs)
    return np.einsum('fn,kjn->fkj', w, h)


def accel_frf_full(fm: FullModel, f: np.ndarray, actuator: int = 0, sensor: int = 2) -> np.ndarray:
    """Continuous act → housing-y acceleration FRF of the full model (k̄, c_m; no lag, no AA)."""
    p = fm.p
    K = fm.stiffness(p.k_mean)
    C = fm.damping(contact=True)
    Ka, Ca = fm.accel_rows()
    out = np.empty(len(f), dtype=complex)
    for i, fi in enumerate(f):
        w = 2 * np.pi * fi
        X = np.linalg.solve(-(w**2) * fm.M + 1j * w * C + K, fm.B_a[:, actuator])
        out[i] = (Ka[sensor] + 1j * w * Ca[sensor]) @ X
    return out


def accel_frf_reduced(
    rm: ReducedModel, f: np.ndarray, actuator: int = 0, sensor: int = 2
) -> np.ndarray:
    """The same FRF on the Ritz-reduced model (check B6)."""
    p = rm.fm.p
    gg = np.outer(rm.g, rm.g)
    K = rm.K_s + p.k_mean * gg
    C = rm.C_nc + p.c_m * gg
    eye = np.eye(rm.r)
    out = np.empty(len(f), dtype=complex)
    for i, fi in enumerate(f):
        w = 2 * np.pi * fi
        eta = np.linalg.solve(-(w**2) * eye + 1j * w * C + K, rm.B_a[:, actuator])
        out[i] = (rm.Ka[sensor] + 1j * w * rm.Ca[sensor]) @ eta
    return out


def fxlms_condition(S_hat: np.ndarray, S: np.ndarray) -> float:
    """min Re λ / |λ| over the eigenvalues λ of Ŝᴴ S (2 × 2 FxLMS convergence condition)."""
    lam = np.linalg.eigvals(S_hat.conj().T @ S)
    return float(np.min(lam.real / np.abs(lam)))


def energy_taps(h: np.ndarray, fractions: tuple[float, ...]) -> list[int]:
    """Smallest numbers of leading taps holding the given fractions of the energy of h."""
    e = np.cumsum(h**2)
    return [int(np.searchsorted(e, fr * e[-1]) + 1) for fr in fractions]
