"""Least-squares harmonic forces under a peak force bound (pure numpy/scipy, no rclpy).

Why: the physical limit of :mod:`avc_bringup.limit` cancels every controlled mesh line with the
least-squares forces, whatever they cost. When the actuators are weak for the disturbance (a
force constant dropped to 0.3 of its value: the forces needed at 500 rpm, 5 N m, are ~3x the
200 N drive limit) that optimum is not reachable by any controller, and a result "below the
limit" says nothing. The reachable optimum is the constrained one: the forces

    u_j(psi) = sum_h Re(U_hj e^{i 2 pi h psi})       (psi the mesh phase, in cycles)

that minimise the residual line power sum_h |E_h + S_h U_h|^2 (E_h the lines the forces act on,
S_h the 2 x 2 path at h f_m) subject to |u_j(psi)| <= u_max for every phase and actuator. The
drive is periodic in the mesh period, so the bound is imposed on a grid of one period with
``GRID_PER_ORDER`` points per cycle of the highest order h_max (a trigonometric polynomial of
degree h_max exceeds its maximum on M equispaced points by at most the factor
1 / cos(pi h_max / M), 2 % at M = 16 h_max, so the grid is bounded by u_max cos(pi / 16) and the
signal's peak is at most u_max; :func:`peak_force` measures on a 4x finer grid). It is
a convex quadratic programme in the 2 H J real cos/sin coefficients, solved by SLSQP
(scipy.optimize) from the unconstrained optimum scaled into the bound.

Coefficients are in the cos/sin convention of the plant's tacho reference X = [cos, sin] per
order: X @ c is the force signal, with c[2h] = Re U_h and c[2h + 1] = -Im U_h.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import minimize

#: Constraint points per cycle of the highest controlled order.
GRID_PER_ORDER = 16


def _grid(orders: np.ndarray, per_order: int) -> np.ndarray:
    """(M, 2H) [cos, sin](2 pi h psi_m) on M = per_order h_max phases of one mesh period."""
    m = per_order * max(1, math.ceil(float(np.max(orders))))
    psi = np.arange(m) / m
    arg = 2.0 * np.pi * np.outer(psi, orders)
    out = np.empty((m, 2 * len(orders)))
    out[:, 0::2] = np.cos(arg)
    out[:, 1::2] = np.sin(arg)
    return out


def _line_map(S: np.ndarray) -> np.ndarray:
    """Real matrix A (2 H K, 2 H J): [Re; Im] of S_h U_h per order and sensor from the cos/sin
    coefficients of U (U_h = c_cos - i c_sin)."""
    h, k, j = S.shape
    A = np.zeros((h, 2, k, h, 2, j))
    for o in range(h):
        A[o, 0, :, o, 0, :] = S[o].real
        A[o, 0, :, o, 1, :] = S[o].imag
        A[o, 1, :, o, 0, :] = S[o].imag
        A[o, 1, :, o, 1, :] = -S[o].real
    return A.reshape(2 * h * k, 2 * h * j)


def _lines_real(E: np.ndarray) -> np.ndarray:
    """(2 H K,) [Re; Im] per order of the complex lines E (H, K), in the order of _line_map."""
    return np.stack([E.real, E.imag], axis=1).reshape(-1)


def to_complex(c: np.ndarray) -> np.ndarray:
    """Complex amplitudes U (H, J) of the cos/sin coefficients c (2H, J)."""
    return c[0::2] - 1j * c[1::2]


def to_real(U: np.ndarray) -> np.ndarray:
    """cos/sin coefficients c (2H, J) of the complex amplitudes U (H, J)."""
    out = np.empty((2 * U.shape[0], U.shape[1]))
    out[0::2] = U.real
    out[1::2] = -U.imag
    return out


def peak_force(U: np.ndarray, orders: np.ndarray) -> np.ndarray:
    """Per actuator, max over one mesh period of |u_j(psi)| [N] of the amplitudes U (H, J)."""
    grid = _grid(np.asarray(orders, dtype=float), 4 * GRID_PER_ORDER)
    return np.abs(grid @ to_real(U)).max(axis=0)


def bounded_step(S: np.ndarray, E: np.ndarray, U: np.ndarray, orders: np.ndarray,
                 u_max: float) -> np.ndarray:
    """The forces U' (H, J) minimising sum_h |E_h + S_h (U'_h - U_h)|^2 with every actuator's
    peak force at most ``u_max`` (module docstring).

    E (H, K) are the lines left in the error with the forces U applied, so E_h + S_h (U'_h -
    U_h) is the linear model of the lines with U'. From U = 0 and E = D (the uncontrolled lines)
    it is the bounded least-squares optimum; repeated on the plant's measured lines it is the
    bounded harmonic-balance iteration.

    :raises ValueError: for a non-positive bound or shapes that do not agree.
    """
    h, k, j = S.shape
    if E.shape != (h, k) or U.shape != (h, j) or len(orders) != h:
        raise ValueError(f'shapes disagree: S {S.shape}, E {E.shape}, U {U.shape}, '
                         f'{len(orders)} orders')
    if not u_max > 0.0:
        raise ValueError(f'u_max must be > 0, got {u_max}')
    A = _line_map(S)
    c_now = to_real(U)

    # c (2H, J) flattened row-major is (h, cos/sin, j): the column order of _line_map and of G.
    def unflat(z: np.ndarray) -> np.ndarray:
        return z.reshape(2 * h, j)

    rhs = _lines_real(E) - A @ c_now.reshape(-1)  # lines with U' = 0 in the linear model
    grid = _grid(np.asarray(orders, dtype=float), GRID_PER_ORDER)  # (M, 2H)
    u_max = u_max * math.cos(math.pi / GRID_PER_ORDER)  # on the grid: the peak between points
    G = np.kron(grid, np.eye(j))  # (M J, 2H J): u_j(psi_m) of z
    z0, *_ = np.linalg.lstsq(A, -rhs, rcond=None)  # the unconstrained optimum
    peak = float(np.abs(G @ z0).max())
    if peak <= u_max:
        return to_complex(unflat(z0))
    z0 = z0 * (0.999 * u_max / peak)
    AtA, Atb = A.T @ A, A.T @ rhs
    scale = float(rhs @ rhs) or 1.0

    def cost(z: np.ndarray) -> tuple[float, np.ndarray]:
        r = rhs + A @ z
        return float(r @ r) / scale, 2.0 * (AtA @ z + Atb) / scale

    cons = ({'type': 'ineq', 'fun': lambda z: u_max - G @ z, 'jac': lambda z: -G},
            {'type': 'ineq', 'fun': lambda z: u_max + G @ z, 'jac': lambda z: G})
    sol = minimize(cost, z0, jac=True, method='SLSQP', constraints=cons,
                   options={'maxiter': 500, 'ftol': 1e-12})
    z = sol.x if np.all(np.abs(G @ sol.x) <= u_max * (1.0 + 1e-6)) else z0
    return to_complex(unflat(z))


__all__ = ['GRID_PER_ORDER', 'bounded_step', 'peak_force', 'to_complex', 'to_real']
