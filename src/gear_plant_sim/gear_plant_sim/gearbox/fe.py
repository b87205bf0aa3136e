"""Full (unreduced) structural model: shaft FE, bearings, housing, torsion (SPEC §2–§4).

DOF layout of q (n = 194), SPEC §2:

* shaft s ∈ {0, 1} (0 = driving, 1 = driven), node i ∈ 0..22: index 92 s + 4 i + {0: u_x,
  1: θ_x, 2: u_y, 3: θ_y};
* housing h ∈ {S1R, S1B, S2R, S2B}: index 184 + 2 h + {0: x, 1: y};
* torsion: φ1 = 192, φ2 = 193.

The structure matrices M, K_s (§4) and the modal damping C_s (§3.7) are built here, together with
the mesh vector g (§3.5), the actuator directions B_a (§3.6), the load direction (f0 = −T_l e_φ2)
and the housing-acceleration output rows (§5).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from .params import GearboxParams

N_NODE_DOF = 4
HOUSING_NAMES = ('S1R', 'S1B', 'S2R', 'S2B')


def shaft_nodes(p: GearboxParams) -> np.ndarray:
    """Node positions z [m]: every key point, elements ≤ ``max_element`` (SPEC §3.2: 23 nodes)."""
    keys = sorted({0.0, p.z_R, p.z_step1, p.z_act1, p.z_gear, p.z_act2, p.z_step2, p.z_B, p.L})
    z = [keys[0]]
    for z0, z1 in itertools.pairwise(keys):
        n_el = math.ceil((z1 - z0) / p.max_element - 1e-9)
        z.extend(z0 + (z1 - z0) * np.arange(1, n_el + 1) / n_el)
    return np.asarray(z)


def _diameter(p: GearboxParams, zm: float) -> float:
    for z0, z1, d in p.shaft_sections:
        if z0 <= zm <= z1:
            return d
    raise ValueError(zm)


def beam_plane(p: GearboxParams, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One bending plane of a shaft: consistent Hermite-cubic EB matrices (SPEC §3.2).

    Per node (u, θ = du/dz); returns (M, K) of size 2 n_nodes.
    """
    n = 2 * len(z)
    M = np.zeros((n, n))
    K = np.zeros((n, n))
    for e in range(len(z) - 1):
        le = z[e + 1] - z[e]
        d = _diameter(p, 0.5 * (z[e] + z[e + 1]))
        A = math.pi * d**2 / 4
        EI = p.E * math.pi * d**4 / 64
        Ke = (
            EI
            / le**3
            * np.array(
                [
                    [12, 6 * le, -12, 6 * le],
                    [6 * le, 4 * le**2, -6 * le, 2 * le**2],
                    [-12, -6 * le, 12, -6 * le],
                    [6 * le, 2 * le**2, -6 * le, 4 * le**2],
                ]
            )
        )
        Me = (
            p.rho
            * A
            * le
            / 420
            * np.array(
                [
                    [156, 22 * le, 54, -13 * le],
                    [22 * le, 4 * le**2, 13 * le, -3 * le**2],
                    [54, 13 * le, 156, -22 * le],
                    [-13 * le, -3 * le**2, -22 * le, 4 * le**2],
                ]
            )
        )
        sl = slice(2 * e, 2 * e + 4)
        K[sl, sl] += Ke
        M[sl, sl] += Me
    return M, K


def node_index(z: np.ndarray, zq: float) -> int:
    """Index of the node at position zq."""
    i = int(np.argmin(np.abs(z - zq)))
    if abs(z[i] - zq) > 1e-9:
        raise ValueError(f'no node at z = {zq}')
    return i


@dataclass(eq=False)
class FullModel:
    """The assembled full model (SPEC §4) and its index maps."""

    p: GearboxParams
    z: np.ndarray
    M: np.ndarray
    K_s: np.ndarray
    C_s: np.ndarray
    """Modal structural damping M Φ diag(2 ζ_s ω) Φᵀ M (§3.7), without c_L, c_eq, c_m."""
    C_add: np.ndarray
    """c_L on φ2 and the actuator branch dampers c_eq n nᵀ (§3.7)."""
    g: np.ndarray
    B_a: np.ndarray
    """(n, 2) actuator directions **n** at the actuator nodes of shaft 2 (§3.6)."""
    e_load: np.ndarray
    """Unit vector on φ2; f0 = −T_l e_load (§4)."""
    housing_y: np.ndarray
    """(4,) indices of the housing y DOFs S1R, S1B, S2R, S2B (sensors s1..s4)."""
    housing_x: np.ndarray
    ring_y: np.ndarray
    """(4,) shaft bearing-node u_y (bearing inner ring centre) of S1R, S1B, S2R, S2B."""
    gear_xy: np.ndarray
    """(4,) u_x, u_y of gear 1 then gear 2."""
    act_xy: np.ndarray
    """(2, 2) u_x, u_y of actuator nodes 1, 2."""
    i_phi1: int
    i_phi2: int

    @property
    def n(self) -> int:
        return self.M.shape[0]

    @property
    def f0(self) -> np.ndarray:
        return -self.p.T_l * self.e_load

    def stiffness(self, k: float) -> np.ndarray:
        """K_s + k g gᵀ."""
        return self.K_s + k * np.outer(self.g, self.g)

    def damping(self, contact: bool) -> np.ndarray:
        """C_s + c_L + c_eq (+ c_m g gᵀ in contact) (§3.7)."""
        C = self.C_s + self.C_add
        if contact:
            C = C + self.p.c_m * np.outer(self.g, self.g)
        return C

    def accel_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """Housing-mass force balance a_j = −(K_s[j,:] q + C_s[j,:] q̇)/m_h (§5): (Ka, Ca)."""
        j = self.housing_y
        return -self.K_s[j, :] / self.p.m_h, -(self.C_s + self.C_add)[j, :] / self.p.m_h


def build_full_model(p: GearboxParams) -> FullModel:
    """Assemble M, K_s, C_s, g, B_a and the index maps (SPEC §2–§4, §3.7)."""
    z = shaft_nodes(p)
    nn = len(z)
    n_shaft = N_NODE_DOF * nn
    n = 2 * n_shaft + 8 + 2
    i_h0 = 2 * n_shaft
    i_phi1, i_phi2 = n - 2, n - 1
    M = np.zeros((n, n))
    K = np.zeros((n, n))
    Mp, Kp = beam_plane(p, z)
    i_R, i_B, i_G = node_index(z, p.z_R), node_index(z, p.z_B), node_index(z, p.z_gear)
    i_A = (node_index(z, p.z_act1), node_index(z, p.z_act2))
    plane_idx = np.arange(nn)
    for s in range(2):
        base = s * n_shaft
        for off in (0, 2):  # x plane (u_x, θ_x), y plane (u_y, θ_y)
            idx = np.empty(2 * nn, dtype=int)
            idx[0::2] = base + N_NODE_DOF * plane_idx + off
            idx[1::2] = base + N_NODE_DOF * plane_idx + off + 1
            M[np.ix_(idx, idx)] += Mp
            K[np.ix_(idx, idx)] += Kp
        gn = base + N_NODE_DOF * i_G
        M[gn, gn] += p.m_g
        M[gn + 2, gn + 2] += p.m_g
        M[gn + 1, gn + 1] += p.I_dg
        M[gn + 3, gn + 3] += p.I_dg
    # bearings (shaft node <-> housing node) and housing (mass m_h, spring k_h to ground), §3.3
    ring_y = []
    housing_y = []
    housing_x = []
    for h, (s, i_node, kb) in enumerate(
        ((0, i_R, p.k_R), (0, i_B, p.k_B), (1, i_R, p.k_R), (1, i_B, p.k_B))
    ):
        for d, off in enumerate((0, 2)):
            a = s * n_shaft + N_NODE_DOF * i_node + off
            b = i_h0 + 2 * h + d
            K[a, a] += kb
            K[b, b] += kb + p.k_h
            K[a, b] -= kb
            K[b, a] -= kb
            M[b, b] += p.m_h
        ring_y.append(s * n_shaft + N_NODE_DOF * i_node + 2)
        housing_x.append(i_h0 + 2 * h)
        housing_y.append(i_h0 + 2 * h + 1)
    # torsion, §3.4
    M[i_phi1, i_phi1] = p.I_gear
    M[i_phi2, i_phi2] = p.I_gear
    K[i_phi1, i_phi1] += p.k_t1
    # mesh vector g, §3.5
    sa, ca = math.sin(p.alpha), math.cos(p.alpha)
    nvec = np.array([sa, ca])
    g = np.zeros(n)
    g1 = N_NODE_DOF * i_G
    g2 = n_shaft + N_NODE_DOF * i_G
    g[g1], g[g1 + 2] = sa, ca
    g[g2], g[g2 + 2] = -sa, -ca
    g[i_phi1], g[i_phi2] = p.r_b, -p.r_b
    # actuators on shaft 2, §3.6: spring k_eq n nᵀ (in K_s), damper c_eq n nᵀ, input direction n
    B_a = np.zeros((n, 2))
    C_add = np.zeros((n, n))
    act_xy = np.zeros((2, 2), dtype=int)
    for j, ia in enumerate(i_A):
        ix = n_shaft + N_NODE_DOF * ia
        dofs = np.array([ix, ix + 2])
        act_xy[j] = dofs
        K[np.ix_(dofs, dofs)] += p.k_eq * np.outer(nvec, nvec)
        C_add[np.ix_(dofs, dofs)] += p.c_eq * np.outer(nvec, nvec)
        B_a[dofs, j] = nvec
    C_add[i_phi2, i_phi2] += p.c_L
    e_load = np.zeros(n)
    e_load[i_phi2] = 1.0
    # structural modal damping on the modes of (M, K_s), §3.7
    lam, Phi = sla.eigh(K, M)
    omega = np.sqrt(np.clip(lam, 0.0, None))
    omega[omega < 1.0] = 0.0  # rigid φ2 mode (no mesh): not an elastic mode
    MPhi = M @ Phi
    C_s = (MPhi * (2.0 * p.zeta_s * omega)) @ MPhi.T
    C_s = 0.5 * (C_s + C_s.T)
    return FullModel(
        p=p,
        z=z,
        M=M,
        K_s=K,
        C_s=C_s,
        C_add=C_add,
        g=g,
        B_a=B_a,
        e_load=e_load,
        housing_y=np.array(housing_y),
        housing_x=np.array(housing_x),
        ring_y=np.array(ring_y),
        gear_xy=np.array([g1, g1 + 2, g2, g2 + 2]),
        act_xy=act_xy,
        i_phi1=i_phi1,
        i_phi2=i_phi2,
    )


def pinned_shaft_frequencies(p: GearboxParams, n_modes: int = 6) -> np.ndarray:
    """One bending plane of a shaft pinned at the bearings, gear m_g and I_d included [Hz] (B1)."""
    z = shaft_nodes(p)
    M, K = beam_plane(p, z)
    i_G = node_index(z, p.z_gear)
    M[2 * i_G, 2 * i_G] += p.m_g
    M[2 * i_G + 1, 2 * i_G + 1] += p.I_dg
    keep = np.setdiff1d(np.arange(M.shape[0]), [2 * node_index(z, p.z_R), 2 * node_index(z, p.z_B)])
    lam = sla.eigh(K[np.ix_(keep, keep)], M[np.ix_(keep, keep)], eigvals_only=True)
    return np.sqrt(lam[:n_modes]) / (2 * math.pi)


def system_modes(fm: FullModel, k: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Undamped modes of (M, K_s + k g gᵀ), k = k̄ by default: (f [Hz], mass-normalised Φ)."""
    k = fm.p.k_mean if k is None else k
    lam, Phi = sla.eigh(fm.stiffness(k), fm.M)
    return np.sqrt(np.clip(lam, 0.0, None)) / (2 * math.pi), Phi


def mesh_energy_share(fm: FullModel, Phi: np.ndarray, k: float | None = None) -> np.ndarray:
    """Share of each mode's strain energy in the mesh spring, k (gᵀφ)² / φᵀ K φ (B4)."""
    k = fm.p.k_mean if k is None else k
    Kt = fm.stiffness(k)
    return k * (fm.g @ Phi) ** 2 / np.einsum('ij,ij->j', Phi, Kt @ Phi)
