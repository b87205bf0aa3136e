# The simulated gearbox (SPEC.md) in lock-step: plant, controller, identifier and driver as four
# processes. ./avc launch gearbox --duration 6 [--run speed_steps=[[2.0,1000.0]]]
# [--plant hardware --backend loopback]
# run_config: the project's gearbox preset (avc_bringup.presets.gearbox_run_config: 500 rpm,
# tacho reference at every mesh order below 4.5 kHz, Newton step of W, sensor noise, N = 300,
# L_s = 256, 1 s pre-identification); the other fields are its overrides (--run FIELD=VALUE),
# and the nodes get exactly the in-process pipeline's parameters (avc_bringup.graph_params).
# A --duration that is not whole frames (with the 1 s pre-identification) is rounded up.
description: gearbox plant (SPEC.md) + modified FxLMS + online S-hat + driver, lock-step
run_config: {preset: gearbox, duration_s: 2.0}
# cpus: the critical path of a frame (plant -> identifier -> controller -> driver) alternates
# between two cores, so that each node wakes on the core its sender is not busy on (measured:
# +4-5 % frames/s, avc_bringup.launcher.node_cpus); ./avc launch --no-pin ignores it.
nodes:
  - name: plant
    package: gear_plant_sim
    executable: plant_node
    params: [common.yaml, gearbox.yaml, plant.yaml]
    cpus: [0]
    parameters: {plant: gearbox}
    ends_run: true
  - name: controller
    package: anc_controller
    executable: controller_node
    params: [common.yaml, gearbox.yaml, controller.yaml]
    cpus: [0]
  - name: identifier
    package: secondary_path_id
    executable: identifier_node
    params: [common.yaml, gearbox.yaml, identifier.yaml]
    cpus: [1]
  - name: driver
    package: actuator_driver
    executable: driver_node
    params: [common.yaml, gearbox.yaml, driver.yaml]
    cpus: [1]
