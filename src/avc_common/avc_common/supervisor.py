"""Identification gate and divergence watchdog of the online-identification loop (pure numpy).

The controller (W) and the identifier (S_hat) each run one :class:`IdentificationSupervisor`
on the same per-frame signals e, e_w, e_s (both nodes receive them), with the same parameters,
so that both take the same decisions without an extra message::

    P_es <- a P_es + (1 - a) mean e_s^2          a = (1 - 1/tau)^N per frame of N samples
    P_m  <- a P_m  + (1 - a) mean (e - e_w)^2    e - e_w = S_hat * v'  (modelled probe response)
    P_w  <- a P_w  + (1 - a) mean e_w^2

    closed -> open   when P_es < ratio P_m     (S_hat explains the probe response to within
                                                -10 log10(ratio) dB and Q has learnt d);
                     P_open = P_w then (the error with W = 0)
    open -> closed   when P_w > watchdog_factor P_open  (watchdog: the loop diverges)

While the gate is closed W is held (zero at the start, reset to zero by the watchdog) and the
identifier runs at its full step; while it is open W adapts and the identifier runs at its
tracking step. When the watchdog fires, the identifier also restores the S_hat it had when the
gate opened (the last estimate that explained the probe; the transient may have corrupted the
tracking updates since). One supervisor per sensor k when decentralised (loop j = k), else one
for all.

With ``fast`` (default: avc_common.kernels.ENABLED) a frame is one compiled call
(kernels.supervise); the numpy form below is the reference it is tested against.
"""

from __future__ import annotations

import numpy as np

from avc_common import kernels


class IdentificationSupervisor:
    """The gate / watchdog state machine; see the module docstring."""

    def __init__(self, ratio: float, tau: int, watchdog_factor: float, channels: int,
                 decentralized: bool, enabled: bool = True, fast: bool | None = None) -> None:
        self.ratio = float(ratio)
        self.tau = tau
        self.watchdog_factor = float(watchdog_factor)
        self.decentralized = bool(decentralized)
        self.fast = kernels.ENABLED if fast is None else fast
        g = channels if decentralized else 1
        self._state = np.zeros((4, g))  # the kernel's P_es, P_m, P_w, P_open (views below)
        self.p_es, self.p_m, self.p_w, self.p_open = self._state
        # The kernels' flags (3, G): open, fired (the watchdog fired in the last frame),
        # started (the gate opened in the last frame), as views below (one kernel argument).
        self._flags = np.zeros((3, g), dtype=bool)
        self._flags[0] = not enabled
        self.open, self.fired, self.started = self._flags
        self.enabled = enabled
        self.samples = 0
        self.resets = 0
        self.opened_at: list[int] = []  # sample index (end of frame) of each opening
        # The same as Python bools (cheaper to test per frame than ndarray.any()).
        self.any_open = not enabled
        self.any_fired = False
        self.any_started = False

    def record(self, n: int, fires: int, starts: int) -> None:
        """Book-keeping after kernels.supervise ran on a frame of n samples (directly or inside
        another kernel, in place on this object's arrays)."""
        self.samples += n
        self.any_fired = fires > 0
        self.any_started = starts > 0
        if fires:
            self.resets += fires
        if starts:
            self.opened_at.append(self.samples)
        self.any_open = bool(self.open.any()) if self.decentralized else bool(self.open[0])

    def update(self, e: np.ndarray, e_w: np.ndarray, e_s: np.ndarray) -> np.ndarray:
        """Take one frame (N, K) of e, e_w, e_s; return the gate state (G,) for this frame."""
        n = len(e)
        self.samples += n
        if not self.enabled:
            return self.open
        decay = (1.0 - 1.0 / self.tau) ** n
        if self.fast:
            # In place: the returned array is the state itself, valid until the next frame.
            fires, starts = kernels.supervise(e, e_w, e_s, self._state, self._flags,
                                              float(decay), self.ratio, self.watchdog_factor,
                                              self.decentralized)
            self.samples -= n  # counted again by record()
            self.record(n, fires, starts)
            return self.open
        m = e - e_w
        if self.decentralized:
            p_es, p_m, p_w = (np.einsum('nk,nk->k', z, z) / n for z in (e_s, m, e_w))
        else:
            p_es, p_m, p_w = (np.array([float(np.vdot(z, z)) / z.size]) for z in (e_s, m, e_w))
        self.p_es = decay * self.p_es + (1.0 - decay) * p_es
        self.p_m = decay * self.p_m + (1.0 - decay) * p_m
        self.p_w = decay * self.p_w + (1.0 - decay) * p_w
        opened = self.open
        fire = opened & (self.watchdog_factor > 0) & (self.p_w > self.watchdog_factor * self.p_open)
        self.fired = fire
        if fire.any():
            self.resets += int(fire.sum())
            opened = opened & ~fire
        start = (~opened) & (~fire) & (self.p_es < self.ratio * self.p_m)
        self.started = start
        if start.any():
            self.p_open = np.where(start, self.p_w, self.p_open)
            self.opened_at.append(self.samples)
            opened = opened | start
        self.open = opened
        self.any_open, self.any_fired = bool(opened.any()), bool(fire.any())
        self.any_started = bool(start.any())
        return opened
