"""Continuous LTI pieces of the reduced plant (SPEC §4, §5, §7).

State s = [η (r), η̇ (r), F_a (2, if the actuator lag is on), x_aa (4 channels × order)], inputs
w = [u1, u2, 1, T_l]. For a configuration c (SPEC §4 table) with mesh stiffness k, mesh damping
c and constant mesh force f_c = ±k δ g:

    η̈ = −(K_s,r + k g_r g_rᵀ) η − (C_r + c g_r g_rᵀ) η̇ + Ψᵀ B_a F_a + f_c,r − T_l Ψᵀ e_φ2
    Ḟ_a = (u − F_a)/τ_a
    a = Ka η + Ca η̇                      (housing force balance, §5)
    x_aa: 4th-order Butterworth on each a_j, cascaded 2nd-order sections in the well-scaled form
          ṗ = ω0 v,  v̇ = ω0 (in − p − 2 ζ v), output p of the last section (DC gain 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .reduction import ReducedModel

CONFIGS = ('SEP', 'FS', 'FD', 'BS', 'BD')
"""Configurations of SPEC §4: separated, front single/double pair, back single/double pair."""
SEP, FS, FD, BS, BD = range(5)


def butterworth_sections(order: int) -> list[float]:
    """Damping ratios ζ of the 2nd-order sections of a Butterworth low-pass of even ``order``."""
    if order == 0:
        return []
    if order % 2:
        raise ValueError('only even anti-alias filter orders are supported')
    return [math.sin(math.pi * (2 * k + 1) / (2 * order)) for k in range(order // 2)]


@dataclass
class StateLayout:
    """Index map of the continuous state s."""

    r: int
    n_fa: int
    n_aa_per_ch: int
    n_ch: int = 4

    @property
    def eta(self) -> slice:
        return slice(0, self.r)

    @property
    def eta_dot(self) -> slice:
        return slice(self.r, 2 * self.r)

    @property
    def fa(self) -> slice:
        return slice(2 * self.r, 2 * self.r + self.n_fa)

    @property
    def aa0(self) -> int:
        return 2 * self.r + self.n_fa

    @property
    def ns(self) -> int:
        return self.aa0 + self.n_ch * self.n_aa_per_ch

    def aa_out(self, ch: int) -> int:
        """Index of the anti-alias filter output (p of the last section) of channel ch."""
        return self.aa0 + ch * self.n_aa_per_ch + self.n_aa_per_ch - 2


def layout_of(rm: ReducedModel) -> StateLayout:
    p = rm.fm.p
    return StateLayout(r=rm.r, n_fa=2 if p.actuator_lag else 0, n_aa_per_ch=p.aa_order)


def config_mesh(rm: ReducedModel, c: int) -> tuple[float, float, float]:
    """(k, c_mesh, constant-force sign) of configuration c (SPEC §4 table)."""
    p = rm.fm.p
    k = (0.0, p.k_s, p.k_d, p.k_s, p.k_d)[c]
    cm = p.c_m if (c != SEP or p.damp_in_gap) else 0.0
    sign = (0.0, 1.0, 1.0, -1.0, -1.0)[c]
    return k, cm, sign


def continuous_matrices(
    rm: ReducedModel, k: float, c_mesh: float, sign: float
) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) with B columns [u1, u2, 1, T_l] for mesh stiffness k, damping c_mesh, f_c sign."""
    p = rm.fm.p
    lay = layout_of(rm)
    r, ns = lay.r, lay.ns
    A = np.zeros((ns, ns))
    B = np.zeros((ns, 4))
    gg = np.outer(rm.g, rm.g)
    A[lay.eta, lay.eta_dot] = np.eye(r)
    A[lay.eta_dot, lay.eta] = -(rm.K_s + k * gg)
    A[lay.eta_dot, lay.eta_dot] = -(rm.C_nc + c_mesh * gg)
    if lay.n_fa:
        A[lay.eta_dot, lay.fa] = rm.B_a
        A[lay.fa, lay.fa] = -np.eye(2) / p.tau_a
        B[lay.fa, 0:2] = np.eye(2) / p.tau_a
    else:
        B[lay.eta_dot, 0:2] = rm.B_a
    B[lay.eta_dot, 2] = sign * k * p.delta * rm.g
    B[lay.eta_dot, 3] = -rm.e_load
    w0 = 2 * math.pi * p.f_aa
    zetas = butterworth_sections(p.aa_order)
    for ch in range(lay.n_ch):
        base = lay.aa0 + ch * lay.n_aa_per_ch
        for sec, zeta in enumerate(zetas):
            ip, iv = base + 2 * sec, base + 2 * sec + 1
            A[ip, iv] = w0
            A[iv, ip] = -w0
            A[iv, iv] = -2 * zeta * w0
            if sec == 0:
                A[iv, lay.eta] += w0 * rm.Ka[ch]
                A[iv, lay.eta_dot] += w0 * rm.Ca[ch]
            else:
                A[iv, ip - 2] += w0
    return A, B


def sensor_rows(rm: ReducedModel) -> np.ndarray:
    """(4, ns) rows giving the sampled sensor outputs (AA filter output, or raw acceleration)."""
    lay = layout_of(rm)
    C = np.zeros((4, lay.ns))
    if lay.n_aa_per_ch:
        for ch in range(4):
            C[ch, lay.aa_out(ch)] = 1.0
    else:
        C[:, lay.eta] = rm.Ka
        C[:, lay.eta_dot] = rm.Ca
    return C


def accel_rows(rm: ReducedModel) -> np.ndarray:
    """(4, ns) rows of the unfiltered housing accelerations a_j (§5)."""
    lay = layout_of(rm)
    C = np.zeros((4, lay.ns))
    C[:, lay.eta] = rm.Ka
    C[:, lay.eta_dot] = rm.Ca
    return C
