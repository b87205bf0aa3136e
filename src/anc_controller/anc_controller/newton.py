"""The Newton step of W: the FxLMS gradient preconditioned by the frame's filtered-reference
matrix, with an effort penalty per block of reference channels (pure numpy).

Why: with one step size, FxLMS adapts each direction of the control at a rate proportional to
the power of its filtered reference. On the gearbox that power spans five decades over the
mesh orders (|S(h f_m)| from 5e-3 to 1.2 m/s^2/N) and, within one order, the 2 x 2 path has an
eigenvalue spread up to ~43: a step stable on the strongest direction leaves the weak ones
seconds from convergence. The Newton step removes the spread. Per frame it minimises the
frame's regularised cost

    J(W) = sum_n |e_w(n)|^2 + sum_b delta_b |W_b|^2,      e_w(n) linear in W through
    Phi[(n, k), (j, i, l)] = xf[k, j, i](n - l)          (xf = S_hat * x, Eq. 14)

whose gradient is g + Delta W (g = Phi^T e_w, the FxLMS gradient of the frame) and whose
Hessian is H + Delta (H = Phi^T Phi, from S_hat and x, never from the noisy error); W moves
by -mu_w (H + Delta)^-1 (g + Delta W). With mu_w = 1 one frame reaches the minimum of J as
S_hat models it; mu_w < 1 leaves margin for the error of S_hat and the plant's transient.

Delta is diagonal: block b of ``block`` reference channels (a cos/sin pair: one mesh order)
gets delta_b = (reg + c (1 - c)) * mean diag(H_bb) / p_b, with p_b the power of its reference
channels in the frame (sum of their mean squares: 1 for a unit cos/sin pair) and c = sqrt(p_b)
(capped at 1) the block's reference amplitude. At c = 1 delta_b is the effort weight of the
order per unit reference power, ``reg`` times the order's mean path gain |S_b|^2: the step is
scale-free per order (the orders' path gains drop out) and a direction much weaker than its
order's mean (lambda / mean < reg) is cancelled only in part instead of with a large force.
The reference amplitude is the order's weight: the regularised optimum of an order whose
reference fades (c < 1, a taper above a cut-off) cancels the fraction p_b / (p_b + delta')
= c / (1 + reg / c) of its line, about c: its drive fades with its reference, continuously;
with p_b = 0 its W leaks to zero at mu_w per frame. This is the "higher-harmonic
control" update U_h <- U_h - mu (S_h^H S_h + delta)^-1 (S_h^H E_h + delta U_h) written in the
time domain of the FxLMS filters, so it needs neither the mesh frequency nor an FFT, and every
other part of the modified FxLMS (e_w, Q, the online S_hat and its probe) stays as it is.

Force weight (``force_weight`` = phi, set by the controller's force limit): a penalty on the
drive's power, phi G sum_b p_b |W_b|^2 (p_b |W_b|^2: twice the power of order b's force), with
G = mean_b (mean diag(H_bb) / p_b) the orders' mean path gain (so phi is dimensionless).
Unlike reg, it costs the same per newton of force at every order: when the drive is too weak
for every line (actuators at 0.3 of their force constant), the regularised optimum gives up
the orders that need the most force per unit of line (the weak paths) and keeps cancelling the
cheap ones, close to the peak-force-bounded optimum (avc_bringup.bounded_forces; 500 rpm,
x 0.3, 180 N, linear model: 16.6 / 11.8 dB at s3 / s4 against the bounded optimum's
16.7 / 14.9). The relative weight reg, scaled up instead, shrinks every order's force by the
same fraction: 11.9 / 7.0 dB. The weight acts a frame late; ``peak_bounded_fraction`` is the
controller's bound on the step itself, so that the drive does not overshoot the limit
meanwhile.
"""

from __future__ import annotations

import numpy as np


def newton_direction(xf2: np.ndarray, eps: np.ndarray, w2: np.ndarray, power: np.ndarray,
                     shape: tuple[int, int, int], block: int,
                     reg: float, force_weight: float = 0.0) -> np.ndarray | None:
    """The Newton direction dW (J, I L_w) of one frame (W <- W - mu dW), or None if it is not
    finite.

    :param xf2: (m K, J I L_w) filtered-reference rows (n, k), columns (j, i, l).
    :param eps: (m, K) the error W descends (e_w).
    :param w2: (J, I L_w) W now.
    :param power: (I,) mean square of each reference channel over the frame.
    :param shape: (J, I, L_w).
    :param block: reference channels per block (2: one cos/sin pair).
    :param reg: effort weight of each block relative to its mean path gain.
    :param force_weight: phi, the weight of the drive's energy relative to the orders' mean
        path gain (module docstring; 0: none).
    """
    nj, ni, lw = shape
    groups = -(-ni // block)
    pad = groups * block - ni
    grad = eps.reshape(-1) @ xf2  # (J I L_w): sum_n sum_k eps_k(n) xf[k,j,i](n - l)
    hess = xf2.T @ xf2
    diag = np.diagonal(hess).reshape(nj, ni, lw)
    if pad:
        diag = np.pad(diag, ((0, 0), (0, pad), (0, 0)))
        power = np.pad(power, (0, pad))
    mean = diag.reshape(nj, groups, block, lw).sum(axis=(0, 2, 3)) / (nj * block * lw)
    p_b = power.reshape(groups, block).sum(axis=1)
    # effort weight per unit reference power, plus the fade term c (1 - c) of a block whose
    # reference amplitude c = sqrt(p_b) is below 1 (its force is then ~c x the full one);
    # a block without reference: pure leakage
    # (a reference on a dead path, mean 0, leaks too)
    live = (p_b > 0.0) & (mean > 0.0)
    c = np.sqrt(np.minimum(p_b, 1.0))
    gain_b = mean / np.where(live, p_b, 1.0)  # the block's path gain per unit reference power
    delta_b = np.where(live, (reg + c * (1.0 - c)) * gain_b, 1.0)
    if force_weight > 0.0 and live.any():
        delta_b = delta_b + np.where(live, force_weight * float(np.mean(gain_b[live])) * p_b, 0.0)
    delta = np.broadcast_to(np.repeat(delta_b, block)[None, :ni, None], (nj, ni, lw)).reshape(-1)
    hess[np.diag_indices_from(hess)] += delta
    with np.errstate(all='ignore'):
        rhs = grad + delta * w2.reshape(-1)
        try:
            step = np.linalg.solve(hess, rhs)
        except np.linalg.LinAlgError:
            return None
    if not np.all(np.isfinite(step)):
        return None
    return step.reshape(nj, ni * lw)


def peak_bounded_fraction(y_old: np.ndarray, dy: np.ndarray, bound: float) -> float:
    """The largest alpha in [0, 1] with max |y_old + alpha dy| <= max(bound, max |y_old|).

    The drive is linear in W: a step dW of the frame's W changes its drive y_old by dy (both
    (N, J), over the frame's references). With the fraction alpha of the step the frame's peak
    stays at the bound, or does not rise where it already exceeds it; the mesh period being a
    fraction of the frame, the next frame's peak is close to this frame's.
    """
    limit = max(float(bound), float(np.max(np.abs(y_old), initial=0.0)))
    with np.errstate(divide='ignore', invalid='ignore'):
        up = np.where(dy > 0.0, (limit - y_old) / dy, np.inf)
        down = np.where(dy < 0.0, (-limit - y_old) / dy, np.inf)
    alpha = float(min(np.min(up, initial=np.inf), np.min(down, initial=np.inf), 1.0))
    return max(alpha, 0.0)


__all__ = ['newton_direction', 'peak_bounded_fraction']
