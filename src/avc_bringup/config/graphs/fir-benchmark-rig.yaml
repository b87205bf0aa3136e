# The paper's FIR benchmark (Eq. 18) with filter lengths for a rig: S-hat of L_s = 256 taps
# leaves room for a device's converter latency on top of the buffering the launcher models
# (--plant hardware: s_hat_delay = d N, delay compensation and the W step scaled for the delay,
# anc_controller.rig_delay), W and Q of 32 taps, mu_w = 0.003 (0.00093 on the bridge with d = 2;
# 0.01 rings here with L_s = 256 even in lock-step). As written it runs the simulated plant in
# lock-step; the hardware swap runs the same controller, identifier and driver against the
# hardware bridge, free-running:
#   ./avc launch fir-benchmark-rig --plant hardware --backend loopback
description: FIR benchmark, filter lengths for a rig's I/O delay (sim lock-step, or --plant hardware)
run_config: {plant: fir-benchmark, frame: 100, duration_s: 3.0, taps: 256, taps_w: 32, taps_q: 32,
             mu_w: 0.003}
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
