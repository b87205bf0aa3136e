"""Parameters of the gearbox plant (SPEC.md §3) and the derived constants A1–A9.

Every field is in SI units. The defaults are the SPEC baseline. The derived quantities are
properties, so a variant (``dataclasses.replace(p, k_R=3e8)``) stays self-consistent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class GearboxParams:
    """All SPEC parameters (SI units). Derived constants are read-only properties."""

    # §3.1 gears (paper Table 1)
    Z: int = 28
    module: float = 3.175e-3
    alpha_deg: float = 20.0
    b: float = 6.35e-3
    C: float = 88.9e-3
    delta: float = 0.1778e-3
    """Half-backlash δ along the LOA [m] (backlash = 2δ)."""
    r_i: float = 15.5e-3
    """Gear body inner radius (Ø31 mm seat) [m]."""
    rho: float = 7850.0
    E: float = 207e9

    # §3.2 shafts
    L: float = 0.368
    d_journal: float = 25e-3
    d_centre: float = 31e-3
    z_step1: float = 0.072
    z_step2: float = 0.296
    z_R: float = 0.040  # noqa: N815 (SPEC name)
    z_B: float = 0.328  # noqa: N815 (SPEC name)
    z_gear: float = 0.184
    z_act1: float = 0.143596
    z_act2: float = 0.224404
    max_element: float = 0.020

    # §3.3 bearings and housing
    k_R: float = 7.1e7  # noqa: N815 (SPEC name)
    k_B: float = 5.3e7  # noqa: N815 (SPEC name)
    m_h: float = 1.0
    k_h: float = 2.0e8

    # §3.4 torsion, drive and load
    k_t1: float = 2.0e4
    T_l: float = 5.0
    c_L: float = 0.05  # noqa: N815 (SPEC name)

    # §3.5 mesh
    c_prime: float = 14e9
    """ISO 6336-1 single-pair stiffness c' = 14 N/(mm·µm) = 14e9 N/m² [per m of face]."""
    zeta_m: float = 0.05
    damp_in_gap: bool = False
    """Keep c_m Λ̇ in the backlash gap (paper, Kahraman & Singh). Default: contact only."""

    # §3.6 actuators
    E_H: float = 30e9
    d_rod: float = 12.7e-3
    l_rod: float = 50e-3
    d33: float = 10e-9
    N_turns: int = 600
    k_c: float = 5.4e6
    """Branch compliance (stinger, redundant bearing, mount) in series with the rod [N/m]."""
    k_eq_override: float | None = None
    """Set the branch stiffness k_eq directly (variants); None = series(k_A, k_c)."""
    zeta_a: float = 0.05
    m_ref_a: float = 1.0
    u_max: float = 200.0
    f_lag: float = 2000.0
    """Actuator lag corner 1/(2π τ_a) [Hz]."""
    actuator_lag: bool = True
    """Eddy-current/amplifier lag Ḟ_a = (u − F_a)/τ_a on (True) or F_a = sat(u) (False)."""

    # §3.7 damping
    zeta_s: float = 0.02

    # §5 anti-alias filter
    aa_order: int = 4
    """Butterworth order (0 = ideal point sampling; only 0 and even orders are supported)."""
    f_aa: float = 4000.0

    # §7 reduction and stepping
    f_cut: float = 20000.0

    # ---------------------------------------------------------------- derived constants (A1–A9)
    @property
    def alpha(self) -> float:
        """Pressure angle α [rad]."""
        return math.radians(self.alpha_deg)

    @property
    def r_p(self) -> float:
        """Pitch radius r_p = Z m / 2 [m]."""
        return 0.5 * self.Z * self.module

    @property
    def r_b(self) -> float:
        """Base radius r_b = r_p cos α [m] (A1)."""
        return self.r_p * math.cos(self.alpha)

    @property
    def r_a(self) -> float:
        """Tip radius r_a = r_p + m [m]."""
        return self.r_p + self.module

    @property
    def p_b(self) -> float:
        """Base pitch p_b = π m cos α [m] (A1)."""
        return math.pi * self.module * math.cos(self.alpha)

    @property
    def Z_alpha(self) -> float:  # noqa: N802 (SPEC name)
        """Length of action Z_α = 2√(r_a² − r_b²) − C sin α [m] (A1)."""
        return 2.0 * math.sqrt(self.r_a**2 - self.r_b**2) - self.C * math.sin(self.alpha)

    @property
    def eps(self) -> float:
        """Contact ratio ε = Z_α / p_b (A2)."""
        return self.Z_alpha / self.p_b

    @property
    def double_fraction(self) -> float:
        """Fraction of the mesh period with two pairs in contact, ε − 1 (A2)."""
        return self.eps - 1.0

    def mesh_frequency(self, rpm: float) -> float:
        """f_m = Z rpm / 60 [Hz] (A3)."""
        return self.Z * rpm / 60.0

    @property
    def k_s(self) -> float:
        """Single-pair mesh stiffness k_s = c' b [N/m] (A4)."""
        return self.c_prime * self.b

    @property
    def k_mean(self) -> float:
        """Mean mesh stiffness k̄ = c_γ b = (0.75 ε + 0.25) c' b [N/m] (A4)."""
        return (0.75 * self.eps + 0.25) * self.k_s

    @property
    def k_d(self) -> float:
        """Double-pair stiffness k_d = (k̄ − k_s (2 − ε))/(ε − 1) [N/m] (A4)."""
        return (self.k_mean - self.k_s * (2.0 - self.eps)) / (self.eps - 1.0)

    @property
    def m_g(self) -> float:
        """Gear body mass (annulus r_i..r_p, width b) [kg] (A5)."""
        return self.rho * math.pi * (self.r_p**2 - self.r_i**2) * self.b

    @property
    def I_pg(self) -> float:  # noqa: N802 (SPEC name)
        """Gear body polar inertia ½ m_g (r_p² + r_i²) [kg m²] (A5)."""
        return 0.5 * self.m_g * (self.r_p**2 + self.r_i**2)

    @property
    def I_dg(self) -> float:  # noqa: N802 (SPEC name)
        """Gear body diametral inertia m_g (3(r_p² + r_i²) + b²)/12 [kg m²]."""
        return self.m_g * (3.0 * (self.r_p**2 + self.r_i**2) + self.b**2) / 12.0

    @property
    def shaft_sections(self) -> tuple[tuple[float, float, float], ...]:
        """(z0, z1, diameter) of the three shaft sections."""
        return (
            (0.0, self.z_step1, self.d_journal),
            (self.z_step1, self.z_step2, self.d_centre),
            (self.z_step2, self.L, self.d_journal),
        )

    @property
    def shaft_mass(self) -> float:
        """Shaft mass ρ Σ A_i l_i [kg] (A8)."""
        return sum(self.rho * math.pi * d**2 / 4 * (z1 - z0) for z0, z1, d in self.shaft_sections)

    @property
    def I_p_shaft(self) -> float:  # noqa: N802 (SPEC name)
        """Shaft polar inertia ρ Σ (π d⁴/32) l_i [kg m²] (A8)."""
        return sum(self.rho * math.pi * d**4 / 32 * (z1 - z0) for z0, z1, d in self.shaft_sections)

    @property
    def I_gear(self) -> float:  # noqa: N802 (SPEC name)
        """Torsional inertia per gear DOF I1 = I2 = I_p,g + I_p,shaft [kg m²] (A5)."""
        return self.I_pg + self.I_p_shaft

    @property
    def m_e(self) -> float:
        """Equivalent mesh mass (r_b²/I1 + r_b²/I2)⁻¹ [kg] (A5)."""
        return 1.0 / (2.0 * self.r_b**2 / self.I_gear)

    @property
    def c_m(self) -> float:
        """Mesh damping c_m = 2 ζ_m √(k̄ m_e) [N s/m] (A5)."""
        return 2.0 * self.zeta_m * math.sqrt(self.k_mean * self.m_e)

    @property
    def F_static(self) -> float:  # noqa: N802 (SPEC name)
        """Static mesh force F̄ = T_l / r_b [N] (A6)."""
        return self.T_l / self.r_b

    @property
    def static_deflection(self) -> float:
        """Static elastic mesh deflection F̄ / k̄ [m] (A6)."""
        return self.F_static / self.k_mean

    @property
    def k_A(self) -> float:  # noqa: N802 (SPEC name)
        """Terfenol-D rod stiffness E^H A / l_r [N/m] (A7)."""
        return self.E_H * math.pi * self.d_rod**2 / 4 / self.l_rod

    @property
    def k_eq(self) -> float:
        """Branch stiffness (1/k_A + 1/k_c)⁻¹ [N/m] (A7), or the override."""
        if self.k_eq_override is not None:
            return self.k_eq_override
        return 1.0 / (1.0 / self.k_A + 1.0 / self.k_c)

    @property
    def c_eq(self) -> float:
        """Branch damping 2 ζ_a √(k_eq · 1 kg) [N s/m] (§3.6)."""
        return 2.0 * self.zeta_a * math.sqrt(self.k_eq * self.m_ref_a)

    @property
    def current_gain(self) -> float:
        """Blocked branch force per coil current k_eq d33 N [N/A] (A7)."""
        return self.k_eq * self.d33 * self.N_turns

    @property
    def tau_a(self) -> float:
        """Actuator lag time constant τ_a = 1/(2π f_lag) [s] (§3.6)."""
        return 1.0 / (2.0 * math.pi * self.f_lag)

    @property
    def first_contact_time(self) -> float:
        """Analytic first-contact time from rest √(2 δ I2 / (T_l r_b)) [s] (A9)."""
        return math.sqrt(2.0 * self.delta * self.I_gear / (self.T_l * self.r_b))

    @property
    def max_phase_step(self) -> float:
        """Validity bound on f_m/(fs R): min(ε − 1, 2 − ε) (§6)."""
        return min(self.eps - 1.0, 2.0 - self.eps)
