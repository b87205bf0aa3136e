# Identifier node (secondary_path_id/identifier_node): online S-hat, energy-weighted probe (Eq. 19).
/**:
  ros__parameters:
    taps: 32
    mu_s: 0.5
    probe: energy
    probe_variance: 0.001
    seed: 0
