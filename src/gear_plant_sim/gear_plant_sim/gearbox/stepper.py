"""Exact piecewise-LTI stepping with split sub-steps (SPEC §7).

The integrated vector is z = [s, u1, u2, 1, Λ] (114 entries at the baseline). For each
configuration c the sub-step map is Z_c(t) = expm(Aug_c t) with Aug_c = [[A_c, B_c], [0, 0]]
and an extra output row Λ_{k+1} = g_rᵀ η_{k+1}; every sub-step is one mat-vec z ← Z z.

* Internal step h = 1/(R fs). Inputs are held (ZOH) over each sample.
* Stiffness switches (ψ crosses ε − 1 or an integer) happen at known instants: the sub-step is
  split at τ quantised to 1/n_tau with the pre-computed product Z_B((1 − τ)h) Z_A(τh)
  (4 transition types × (n_tau − 1) levels).
* Contact events: when Λ at the end of a sub-step changes class (gap |Λ| ≤ δ, front Λ > δ,
  back Λ < −δ), the crossing is located by linear interpolation τ = (±δ − Λ_k)/(Λ_{k+1} − Λ_k),
  quantised, and the sub-step is redone with the split matrix (8 transition types).
  Choices (SPEC leaves them open): the contact part of a split contact sub-step uses the
  stiffness class at the *start* of the sub-step (a stiffness switch in the same sub-step is
  ignored there); τ is rounded to the nearest level (level 0 = whole sub-step in the new class,
  level n_tau = whole sub-step in the old class); a direct front ↔ back jump inside one sub-step
  is treated as leaving contact. With these choices the start-up run (check D5) reproduces the
  reference implementation (10 contact starts on the sample grid, separation over at 5.0 ms,
  peak 1096.6 N); the late grazing contacts are knife-edge events (a few nm) that other
  equally valid choices resolve differently (12 starts, 6.8 ms).
* The constant-input column is Q + T_l P, so ``set_load`` only rewrites one column.
* Fast path (``Stepper.run_samples``, an implementation choice): the product of the R sub-step
  maps of a sample, with extra rows giving Λ after each inner sub-step, is cached per sub-step
  pattern; a sample is one (114 + R − 1)² mat-vec while Λ stays in its class at every sub-step
  end, otherwise the sample is redone sub-step by sub-step with the event logic above. The
  result equals the per-sub-step path up to rounding (~1e-13 relative); every run is still
  deterministic and frame-partition invariant, because the unit of work is the sample.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg as sla

from .reduction import ReducedModel
from .statespace import (
    BD,
    BS,
    CONFIGS,
    FD,
    FS,
    SEP,
    config_mesh,
    continuous_matrices,
    layout_of,
)

STIFF_TRANSITIONS = ((FS, FD), (FD, FS), (BS, BD), (BD, BS))
CONTACT_TRANSITIONS = (
    (FS, SEP),
    (FD, SEP),
    (BS, SEP),
    (BD, SEP),
    (SEP, FS),
    (SEP, FD),
    (SEP, BS),
    (SEP, BD),
)
TRANSITIONS = STIFF_TRANSITIONS + CONTACT_TRANSITIONS


def augmented_maps(rm: ReducedModel, h: float, n_tau: int) -> list[np.ndarray]:
    """expm(Aug_c h) for the 5 configurations, then the split products
    Z_b((1 − j/n_tau) h) Z_a(j h/n_tau) for every transition (a, b) and j = 1..n_tau − 1, on the
    augmented vector [s, u1, u2, 1, T_l]."""
    ns = layout_of(rm).ns
    na = ns + 4
    E: list[list[np.ndarray]] = []
    for c in range(len(CONFIGS)):
        A, B = continuous_matrices(rm, *config_mesh(rm, c))
        aug = np.zeros((na, na))
        aug[:ns, :ns] = A
        aug[:ns, ns:] = B
        E.append([sla.expm(aug * (h * j / n_tau)) for j in range(1, n_tau + 1)])
    out = [E[c][n_tau - 1] for c in range(len(CONFIGS))]
    for a, b in TRANSITIONS:
        for j in range(1, n_tau):
            out.append(E[b][n_tau - j - 1] @ E[a][j - 1])
    return out


class MatrixBank:
    """All sub-step maps: 5 full steps + 12 transition types × (n_tau − 1) split levels."""

    def __init__(
        self,
        rm: ReducedModel,
        h: float,
        n_tau: int,
        T_l: float,
        aug: list[np.ndarray] | None = None,
    ) -> None:
        self.rm = rm
        self.h = h
        self.n_tau = n_tau
        lay = layout_of(rm)
        self.lay = lay
        ns = lay.ns
        self.ns = ns
        self.nz = ns + 4
        aug_list = augmented_maps(rm, h, n_tau) if aug is None else aug
        self._aug = aug_list
        self.Z: list[np.ndarray] = [np.zeros((self.nz, self.nz)) for _ in aug_list]
        for Zi, Ei in zip(self.Z, aug_list, strict=True):
            Zi[:ns, : ns + 2] = Ei[:ns, : ns + 2]
            Zi[ns : ns + 3, ns : ns + 3] = np.eye(3)
        self.set_load(T_l)

    @property
    def n_matrices(self) -> int:
        return len(self.Z)

    def set_load(self, T_l: float) -> None:
        """Rewrite the constant-input column of every map, Q + T_l P, and its Λ-row entry."""
        ns, eta = self.ns, self.lay.eta
        g = self.rm.g
        for Zi, Ei in zip(self.Z, self._aug, strict=True):
            Zi[:ns, ns + 2] = Ei[:ns, ns + 2] + T_l * Ei[:ns, ns + 3]
            Zi[ns + 3, : ns + 3] = g @ Zi[eta, : ns + 3]

    def full(self, c: int) -> int:
        """Index of the full-step map of configuration c."""
        return c

    def split(self, a: int, b: int, level: int) -> int:
        """Index of Z_b((1 − level/n_tau) h) Z_a(level h / n_tau)."""
        t = TRANSITIONS.index((a, b))
        return len(CONFIGS) + t * (self.n_tau - 1) + level - 1


class Schedule:
    """The known stiffness schedule of one frame (SPEC §7, non-smoothness 1).

    idx_f[k]: the front-contact map of sub-step k (FS, FD or a split FS↔FD); idx_b (lazy): the
    same for back contact; d0[k]: two pairs in contact at the start of sub-step k; dbl: the same
    at the sample instants (for the mesh force).
    """

    __slots__ = ('_idx_b', '_to_back', 'd0', 'dbl', 'frac', 'idx_f')

    def __init__(
        self,
        idx_f: list[int],
        d0: list[bool],
        dbl: np.ndarray,
        frac: np.ndarray,
        to_back: list[int],
    ) -> None:
        self.idx_f = idx_f
        self.d0 = d0
        self.dbl = dbl
        self.frac = frac
        self._to_back = to_back
        self._idx_b: list[int] | None = None

    @property
    def idx_b(self) -> list[int]:
        if self._idx_b is None:
            tb = self._to_back
            self._idx_b = [tb[i] for i in self.idx_f]
        return self._idx_b


class Stepper:
    """Advances z over frames of samples; owns the contact/stiffness switch logic (SPEC §7)."""

    def __init__(self, bank: MatrixBank, R: int, eps: float, delta: float) -> None:
        self.bank = bank
        self.R = R
        self.n_tau = bank.n_tau
        self.eps_m1 = eps - 1.0
        self.delta = delta
        nt = bank.n_tau
        self._sample_cache: dict[tuple[int, ...], np.ndarray] = {}
        self._split_tab = {
            ab: [bank.split(*ab, j) if 0 < j < nt else -1 for j in range(nt + 1)]
            for ab in TRANSITIONS
        }
        to_back = [-1] * bank.n_matrices
        to_back[FS], to_back[FD] = BS, BD
        for (a, b), (c, d) in (((FS, FD), (BS, BD)), ((FD, FS), (BD, BS))):
            for j in range(1, nt):
                to_back[bank.split(a, b, j)] = bank.split(c, d, j)
        self._to_back = to_back

    def schedule(self, c: np.ndarray) -> Schedule:
        """The stiffness schedule from the phases c [cycles] at the n R + 1 sub-step boundaries:
        ψ = frac(c); two pairs for ψ < ε − 1. A sub-step in which the class changes is split at
        the crossing (double → single at floor(c) + ε − 1, single → double at floor(c) + 1),
        τ = (c_cross − c_k)/(c_{k+1} − c_k) rounded to the nearest 1/n_tau."""
        R = self.R
        fl = np.floor(c)
        frac = c - fl
        dbl = frac < self.eps_m1
        d0 = dbl[:-1]
        idx = d0 + FS  # FS (one pair) or FD = FS + 1 (two pairs)
        change = d0 != dbl[1:]
        if change.any():
            changes = np.flatnonzero(change)
            nt = self.n_tau
            em1 = self.eps_m1
            cl = c.tolist()
            fll = fl.tolist()
            tab_ds = self._split_tab[(FD, FS)]
            tab_sd = self._split_tab[(FS, FD)]
            for k in changes.tolist():
                was_dbl = bool(d0[k])
                cross = fll[k] + (em1 if was_dbl else 1.0)
                tau = (cross - cl[k]) / (cl[k + 1] - cl[k])
                lev = math.floor(tau * nt + 0.5)
                if lev <= 0:
                    idx[k] = FS if was_dbl else FD
                elif lev < nt:
                    idx[k] = (tab_ds if was_dbl else tab_sd)[lev]
        return Schedule(idx.tolist(), d0.tolist(), dbl[:-1:R], frac[:-1:R], self._to_back)

    # ------------------------------------------------------------------ sample products
    def clear_cache(self) -> None:
        """Forget the cached sample products (after the maps changed, e.g. ``set_load``)."""
        self._sample_cache.clear()

    def sample_map(self, key: tuple[int, ...]) -> np.ndarray:
        """(W, W) product of the R sub-step maps ``key`` (W = nz + R − 1), with the extra rows
        Λ after sub-steps 1 .. R − 1 (cached; equal to R single sub-steps up to rounding)."""
        P = self._sample_cache.get(key)
        if P is not None:
            return P
        bank = self.bank
        nz, R = bank.nz, self.R
        W = nz + R - 1
        P = np.zeros((W, W))
        acc = np.eye(nz)
        for r, idx in enumerate(key):
            acc = bank.Z[idx] @ acc
            if r < R - 1:
                P[nz + r, :nz] = acc[nz - 1]
        P[:nz, :nz] = acc
        self._sample_cache[key] = P
        return P

    def _sample_maps(self, idx: list[int], i0: int, i1: int) -> list[np.ndarray]:
        """The sample products of samples i0..i1 − 1 for the sub-step map indices idx."""
        R = self.R
        cache = self._sample_cache
        smap = self.sample_map
        out = []
        for i in range(i0, i1):
            key = tuple(idx[i * R : i * R + R])
            P = cache.get(key)
            out.append(smap(key) if P is None else P)
        return out

    def run_samples(
        self, hist: np.ndarray, u: np.ndarray, sch: Schedule, starts: np.ndarray
    ) -> None:
        """Fast path: one (W × W) mat-vec per sample while the contact class is the same at every
        sub-step end; a sample in which it changes is redone sub-step by sub-step with the
        switch logic (``_substeps``).

        Samples are stepped optimistically in blocks (the class at the block start assumed
        throughout) and the Λ values of every sub-step end are checked afterwards in one
        vectorised test; from the first sample that left its class the block is discarded and
        that sample is redone exactly. Either way each sample sees the same operations, so the
        result does not depend on the blocking (nor on the frame partition).

        hist (≥ n + 1, W): row 0 holds the frame's initial z in its first nz entries; row i + 1
        receives z after sample i. u (n, 2): saturated inputs. starts (n,): contact starts."""
        R = self.R
        n = len(u)
        nz, ns = self.bank.nz, self.bank.ns
        il = nz - 1
        delta = self.delta
        u0 = u[:, 0].tolist()
        u1 = u[:, 1].tolist()
        iu0, iu1 = ns, ns + 1
        dot = np.dot
        i = 0
        block = 64
        while i < n:
            lam = hist[i, il]
            cls = 1 if lam > delta else (2 if lam < -delta else 0)
            i1 = min(n, i + block)
            if cls == 0:
                maps = [self.sample_map((SEP,) * R)] * (i1 - i)
            else:
                maps = self._sample_maps(sch.idx_f if cls == 1 else sch.idx_b, i, i1)
            for s, P in enumerate(maps, i):
                row = hist[s]
                row[iu0] = u0[s]  # the held input of sample s (ZOH)
                row[iu1] = u1[s]
                dot(P, row, out=hist[s + 1])
            lam_ends = hist[i + 1 : i1 + 1, il:]  # Λ at every sub-step end of samples i..i1 − 1
            if cls == 1:
                bad = lam_ends <= delta
            elif cls == 0:
                bad = np.abs(lam_ends) > delta
            else:
                bad = lam_ends >= -delta
            bad = bad.any(axis=1)
            if not bad.any():
                starts[i:i1] = 0
                i = i1
                block = 64
                continue
            j = i + int(np.argmax(bad))
            starts[i:j] = 0
            # redo sample j exactly (its inputs are in hist[j]), then continue in short blocks
            hist[j + 1, :nz] = self._substeps(hist[j, :nz].copy(), j * R, sch, starts, j)
            i = j + 1
            block = 4

    def run(
        self, z: np.ndarray, u: np.ndarray, sch: Schedule, hist: np.ndarray, starts: np.ndarray
    ) -> np.ndarray:
        """Reference path, one mat-vec per sub-step: step len(u) samples from z (a copy is
        returned); hist (≥ n, nz) receives z at each sample instant."""
        ns = self.bank.ns
        u_list = u.tolist()
        for i in range(len(u_list)):
            z[ns : ns + 2] = u_list[i]
            hist[i] = z
            z = self._substeps(z, i * self.R, sch, starts, i)
        return z

    def _substeps(
        self, z: np.ndarray, k: int, sch: Schedule, starts: np.ndarray, i: int
    ) -> np.ndarray:
        """R exact sub-steps with the switch logic, from sub-step k of the frame (sample i)."""
        Zl = self.bank.Z
        delta = self.delta
        idx_f = sch.idx_f
        lam = z[-1]
        cls = 1 if lam > delta else (2 if lam < -delta else 0)
        n_start = 0
        for kk in range(k, k + self.R):
            if cls == 0:
                zn = Zl[SEP] @ z
            elif cls == 1:
                zn = Zl[idx_f[kk]] @ z
            else:
                zn = Zl[sch.idx_b[kk]] @ z
            lam = zn[-1]
            ncls = 1 if lam > delta else (2 if lam < -delta else 0)
            if ncls != cls:
                zn = self._event(z, zn, cls, ncls, kk, sch)
                lam = zn[-1]
                ncls = 1 if lam > delta else (2 if lam < -delta else 0)
                if cls == 0 and ncls != 0:
                    n_start += 1
            z = zn
            cls = ncls
        starts[i] = n_start
        return z

    def _event(
        self, z: np.ndarray, zn: np.ndarray, cls: int, ncls: int, k: int, sch: Schedule
    ) -> np.ndarray:
        """Redo a sub-step in which the contact class changed, split at the located crossing
        τ = (±δ − Λ_k)/(Λ_{k+1} − Λ_k), rounded to the nearest 1/n_tau."""
        lam0, lam1 = z[-1], zn[-1]
        if cls != 0 and ncls != 0:
            ncls = 0  # front <-> back in one sub-step: treat as leaving contact
        side = cls if cls != 0 else ncls
        bound = self.delta if side == 1 else -self.delta
        tau = (bound - lam0) / (lam1 - lam0)
        nt = self.n_tau
        lev = math.floor(tau * nt + 0.5)
        if lev >= nt:
            return zn  # crossing at the end: the old configuration held for the whole sub-step
        Zl = self.bank.Z
        dbl = sch.d0[k]
        if cls != 0:  # leaving contact; the contact part uses the stiffness at the sub-step start
            if lev <= 0:
                return Zl[SEP] @ z
            a = (FD if dbl else FS) if cls == 1 else (BD if dbl else BS)
            return Zl[self._split_tab[(a, SEP)][lev]] @ z
        # entering contact; the contact part also uses the stiffness at the sub-step start
        if lev <= 0:
            return Zl[sch.idx_f[k] if ncls == 1 else sch.idx_b[k]] @ z
        b = (FD if dbl else FS) if ncls == 1 else (BD if dbl else BS)
        return Zl[self._split_tab[(SEP, b)][lev]] @ z
