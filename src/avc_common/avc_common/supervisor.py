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
"""

from __future__ import annotations

import numpy as np


class IdentificationSupervisor:
    """The gate / watchdog state machine; see the module docstring."""

    def __init__(self, ratio: float, tau: int, watchdog_factor: float, channels: int,
                 decentralized: bool, enabled: bool = True) -> None:
        self.ratio = ratio
        self.tau = tau
        self.watchdog_factor = watchdog_factor
        self.decentralized = decentralized
        g = channels if decentralized else 1
        self.p_es = np.zeros(g)
        self.p_m = np.zeros(g)
        self.p_w = np.zeros(g)
        self.p_open = np.zeros(g)
        self.open = np.full(g, not enabled)
        self.enabled = enabled
        self.samples = 0
        self.resets = 0
        self.opened_at: list[int] = []  # sample index (end of frame) of each opening
        self.fired = np.zeros(g, dtype=bool)  # the watchdog fired in the last frame
        self.started = np.zeros(g, dtype=bool)  # the gate opened in the last frame

    def update(self, e: np.ndarray, e_w: np.ndarray, e_s: np.ndarray) -> np.ndarray:
        """Take one frame (N, K) of e, e_w, e_s; return the gate state (G,) for this frame."""
        n = len(e)
        self.samples += n
        if not self.enabled:
            return self.open
        decay = (1.0 - 1.0 / self.tau) ** n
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
        return opened
