# The simulated gearbox (SPEC.md, issue 4) in lock-step: plant, controller, identifier and driver
# as four processes. ./avc launch gearbox --duration 2 [--run method=fxlms-true-s ...]
# run_config: the project's gearbox preset (avc_bringup.presets.gearbox_run_config: 500 rpm,
# tacho reference at 1, 2, 3 f_m, sensor noise, N = 150, L_s = 128, 1 s pre-identification);
# the other fields are its overrides (--run FIELD=VALUE, e.g. speed_steps=[[2.0,1000.0]]), and
# the nodes get exactly the in-process pipeline's parameters (avc_bringup.graph_params).
# (1 s pre-identification + duration_s must be whole frames of 150 samples: 0.5, 2, 3.5 s ...)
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
