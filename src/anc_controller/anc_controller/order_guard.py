"""Per-order divergence guard of the Newton step (pure numpy).

Why: the Newton step (anc_controller.newton) inverts S_hat order by order. Where S_hat is poorly
known, in the orders of the anti-alias roll-off above ~3.5 kHz (|S| ~300x below the resonances,
so the identification's relative error there is ~20x its broadband error), an order's loop
matrix (S_h^H S_h + delta)^-1 S_h^H S can have an eigenvalue with a negative real part after a
re-identification, and that one order grows until the global watchdog resets every order
(measured: a reversal of the actuators at 2 s, 4 of 30 seeds, 500 rpm; the failing orders were
16 f_m and 19 f_m, eigenvalues -0.5 and -48, while every other order was at 0.8-1.0). The
guard watches each order on its own and switches off only the order that diverges.

Per frame and block b of reference channels (one order's cos/sin pair) it measures the
amplitude^2 of the order's line in the error W descends, summed over the sensors,

    A_b^2 = sum_k sum_{i in b} 2 (x_i^T e_k)^2 / (n^2 p_i),     p_i = x_i^T x_i / n,

(for a reference x_i = c cos(w n) and a line E cos(w n + phi) in e_k, 2 (x_i^T e_k)^2 / (n^2
p_i) = E^2 cos^2 phi). In a frame with W_b = 0 throughout, A_b^2 is the order's uncontrolled
level D_b^2 (the baseline). A stable Newton step only lowers an order below it; an order
that stands ``factor`` times above its baseline (power) with W_b != 0 is diverging (or its W
is stale after a change of speed): W_b is reset to zero and held for a number of frames that
grows fourfold with every trip (1, 4, 16, ... up to ``hold_max``), so that an order the model cannot
control stays off instead of being cycled. An order that falls below its baseline / factor is
converged: its trip count returns to zero.

A baseline holds for the frequency it was measured at: the order's line in d moves with the
structural resonances as the speed changes (measured in a 500 -> 1500 rpm run-up: with
baselines of the start, orders 1-17 tripped 7-15 times at ratios up to 24 while every one of
them was under control, -0.4 dB over the run). Each block's frequency is read from its
cos/sin pair (the phase advance per sample of x_2b + i x_2b+1); once it has moved by more than
``freq_tol`` (relative) from the baseline's, the baseline is void and the order is not
guarded until W is reset everywhere (``reset``, the watchdog's re-identification) and its
level without control is measured again. A block of one channel has no frequency to read and
its baseline holds at any speed.
"""

from __future__ import annotations

import numpy as np


class OrderGuard:
    """Watches the blocks of the Newton step; see the module docstring."""

    def __init__(self, n_ref: int, block: int, factor: float, hold_max: int,
                 freq_tol: float = 0.02) -> None:
        if factor <= 1.0:
            raise ValueError(f'order guard factor must be > 1, got {factor}')
        if freq_tol <= 0.0:
            raise ValueError(f'order guard frequency tolerance must be > 0, got {freq_tol}')
        self.block = block
        self.n_ref = n_ref
        self.freq_tol = float(freq_tol)
        self.groups = -(-n_ref // block)
        self.factor = float(factor)
        self.hold_max = int(hold_max)
        self.baseline = np.full(self.groups, np.nan)  # D_b^2, NaN until measured
        self.omega = np.full(self.groups, np.nan)  # the frequency of each baseline [rad/sample]
        self.hold = np.zeros(self.groups, dtype=int)  # frames left with W_b held at zero
        self.trips = np.zeros(self.groups, dtype=int)  # trips since the block last converged
        self.events: list[tuple[int, int]] = []  # (sample at the end of the frame, block)

    def amplitudes(self, x: np.ndarray, eps: np.ndarray) -> np.ndarray:
        """A_b^2 (groups,) of the frame: x (n, I) references, eps (n, K) error."""
        n = len(x)
        p = np.einsum('ni,ni->i', x, x) / max(n, 1)
        proj = x.T @ eps  # (I, K)
        with np.errstate(divide='ignore', invalid='ignore'):
            per = np.where(p > 0.0, 2.0 * np.einsum('ik,ik->i', proj, proj) / (n * n * p), 0.0)
        pad = self.groups * self.block - len(per)
        if pad:
            per = np.pad(per, (0, pad))
        return per.reshape(self.groups, self.block).sum(axis=1)

    def frequencies(self, x: np.ndarray) -> np.ndarray:
        """Each block's frequency [rad/sample] (groups,) from its first two channels (NaN for a
        block of one channel or without reference)."""
        out = np.full(self.groups, np.nan)
        if self.block < 2 or len(x) < 2:
            return out
        cols = np.arange(self.groups) * self.block
        ok = cols + 1 < self.n_ref
        z = x[:, cols[ok]] + 1j * x[:, cols[ok] + 1]
        turn = np.sum(z[1:] * np.conj(z[:-1]), axis=0)
        out[ok] = np.where(np.abs(turn) > 0.0, np.abs(np.angle(turn)), np.nan)
        return out

    def observe(self, x: np.ndarray, eps: np.ndarray, zero: np.ndarray,
                sample: int, lag: int = 0) -> np.ndarray:
        """One frame: x (n, I), eps (n, K), zero (groups,) whether W_b was zero throughout the
        frames whose drive makes this frame's error (this frame; with a rig's I/O delay also the
        frames before it, AdaptiveController); ``lag`` those frames before it (0 in
        lock-step): a hold is that much longer, so that the drive of the W it resets has left
        the error before the order is released. Returns the mask (groups,) of the blocks whose
        W must be zero after this frame's step (tripped now, or held)."""
        amp = self.amplitudes(x, eps)
        omega = self.frequencies(x)
        live = amp > 0.0
        # baseline: the level of a frame without control of the order, at its frequency
        fresh = zero & live
        self.baseline = np.where(fresh, amp, self.baseline)
        self.omega = np.where(fresh, omega, self.omega)
        with np.errstate(invalid='ignore'):
            moved = np.abs(omega - self.omega) > self.freq_tol * self.omega  # NaN: False
            self.baseline[moved] = np.nan  # void: measured at another speed
            self.omega[moved] = np.nan
            known = np.isfinite(self.baseline)
            # (not while held: through a rig's I/O delay the line of a W just reset stays in
            # the error for the frames its drive is still on the way)
            trip = ~zero & known & (amp > self.factor * self.baseline) & (self.hold == 0)
            converged = ~zero & known & (amp * self.factor < self.baseline)
        self.trips[converged] = 0
        for b in np.flatnonzero(trip):
            self.trips[b] += 1
            self.hold[b] = min(self.hold_max, 4 ** (self.trips[b] - 1)) + lag
            self.events.append((sample, int(b)))
        held = self.hold > 0
        self.hold[held & ~trip] -= 1  # a hold counts the frames after the trip's
        return held

    def reset(self) -> None:
        """Forget baselines, holds and trips (the controller's W was reset everywhere)."""
        self.baseline[:] = np.nan
        self.omega[:] = np.nan
        self.hold[:] = 0
        self.trips[:] = 0


__all__ = ['OrderGuard']
