# The paper's FIR benchmark (Eq. 18) with filter lengths for a rig: S-hat long enough to absorb
# the I/O delay of a DAQ (L_s = 256 taps >= d N + 5 = 205 for d = 2 frames of N = 100) and a
# smaller W step (mu_w = 0.001: the delay lowers the stable step; at 0.002 the start-up already
# rang, and 9 of 38 runs did not recover within 3 s after a 1.5 s link cut, docs/HARDWARE.md).
# As written it runs the simulated plant in lock-step; the hardware swap runs the same
# controller, identifier and driver against the hardware bridge, free-running:
#   ./avc launch fir-benchmark-rig --plant hardware --backend loopback
description: FIR benchmark, filter lengths for a rig's I/O delay (sim lock-step, or --plant hardware)
run_config: {plant: fir-benchmark, frame: 100, duration_s: 3.0, taps: 256, taps_w: 32, taps_q: 32,
             mu_w: 0.001}
nodes:
  - name: plant
    package: gear_plant_sim
    executable: plant_node
    params: [common.yaml, plant.yaml]
    ends_run: true
  - name: controller
    package: anc_controller
    executable: controller_node
    params: [common.yaml, controller.yaml]
  - name: identifier
    package: secondary_path_id
    executable: identifier_node
    params: [common.yaml, identifier.yaml]
  - name: driver
    package: actuator_driver
    executable: driver_node
    params: [common.yaml, driver.yaml]
