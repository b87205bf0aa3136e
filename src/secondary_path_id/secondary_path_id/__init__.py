"""Online secondary-path identification for Gearbox AVC, with the energy-weighted probe (Eq. 19)."""
