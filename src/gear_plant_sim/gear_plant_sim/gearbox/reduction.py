"""Ritz reduction of the full model (SPEC §7, "Reduction").

Ψ = the undamped modes of (M, K̄ = K_s + k̄ g gᵀ) below f_cut (42 modes at 20 kHz) plus the static
corrections K̄⁻¹ [g, b_a1, b_a2, e_load], orthonormalised by the reduced eigenproblem, so that
Ψᵀ M Ψ = I and Ψᵀ K̄ Ψ = diag(ω²) (46 vectors, the highest at 46.9 kHz).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from .fe import FullModel


@dataclass(eq=False)
class ReducedModel:
    """Reduced matrices in Ritz coordinates η (q = Ψ η)."""

    fm: FullModel
    Psi: np.ndarray
    """(n, r) Ritz basis, mass-normalised."""
    f_ritz: np.ndarray
    """(r,) frequencies of the Ritz vectors on K̄ [Hz]."""
    K_s: np.ndarray
    C_nc: np.ndarray
    """Ψᵀ (C_s + c_L + c_eq) Ψ: damping without the mesh damper."""
    g: np.ndarray
    B_a: np.ndarray
    e_load: np.ndarray
    Ka: np.ndarray
    """(4, r) housing-acceleration rows on η (§5)."""
    Ca: np.ndarray
    """(4, r) housing-acceleration rows on η̇ (§5)."""

    @property
    def r(self) -> int:
        return self.Psi.shape[1]

    def rows(self, dofs: np.ndarray) -> np.ndarray:
        """Rows of Ψ mapping η to the physical DOFs ``dofs``."""
        return self.Psi[np.asarray(dofs).ravel(), :]


def ritz_basis(fm: FullModel, f_cut: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Ψ and its frequencies [Hz] (SPEC §7)."""
    p = fm.p
    f_cut = p.f_cut if f_cut is None else f_cut
    Kbar = fm.stiffness(p.k_mean)
    lam, Phi = sla.eigh(Kbar, fm.M)
    keep = np.sqrt(np.clip(lam, 0, None)) / (2 * math.pi) < f_cut
    F = np.column_stack([fm.g, fm.B_a[:, 0], fm.B_a[:, 1], fm.e_load])
    S = sla.solve(Kbar, F, assume_a='pos')
    X = np.column_stack([Phi[:, keep], S])
    lam_r, V = sla.eigh(X.T @ Kbar @ X, X.T @ fm.M @ X)
    Psi = X @ V
    return Psi, np.sqrt(np.clip(lam_r, 0, None)) / (2 * math.pi)


def reduce_model(fm: FullModel, f_cut: float | None = None) -> ReducedModel:
    """Project the full model on the Ritz basis (SPEC §7)."""
    Psi, f = ritz_basis(fm, f_cut)
    Ka, Ca = fm.accel_rows()
    return ReducedModel(
        fm=fm,
        Psi=Psi,
        f_ritz=f,
        K_s=Psi.T @ fm.K_s @ Psi,
        C_nc=Psi.T @ (fm.C_s + fm.C_add) @ Psi,
        g=Psi.T @ fm.g,
        B_a=Psi.T @ fm.B_a,
        e_load=Psi.T @ fm.e_load,
        Ka=Ka @ Psi,
        Ca=Ca @ Psi,
    )
