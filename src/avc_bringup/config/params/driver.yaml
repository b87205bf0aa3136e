# Driver node (actuator_driver/driver_node): control + probe -> safe drive, a lifecycle node.
# Limits that never bind in the simulated runs (the lock-step graph stays bit-identical to the
# in-process pipeline); the hardware swap (./avc launch ... --plant hardware) turns the watchdog
# on. The GMA parameters (SPEC §3.6; current gain k_eq d33 N = 30.25 N/A) are read by the
# hardware bridge too (force -> coil current -> amplifier volts).
/**:
  ros__parameters:
    autostart: true            # configure + activate at start-up (no lifecycle manager)
    force_limit: 200.0         # |u| [N]
    current_limit: 10.0        # |I| [A] (302.5 N: the force limit binds first)
    slew_rate: 0.0             # |du/dt| [N/s], 0 = off
    ramp_time_s: 0.05          # disable / deactivate / watchdog: ramp to zero over [s]
    watchdog_timeout_s: 0.0    # 0 = off (lock-step); hardware: 0.2
    gma_youngs_modulus: 30.0e9 # E^H [Pa]
    gma_rod_diameter: 0.0127   # [m]
    gma_rod_length: 0.05       # [m]
    gma_d33: 10.0e-9           # [m/A per turn]
    gma_turns: 600
    gma_branch_stiffness: 5.4e6  # k_c in series with the rod [N/m]
