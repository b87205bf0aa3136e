# The paper's FIR benchmark (Sec. 4.3, Eq. 18) in lock-step: plant, controller, identifier and
# driver as four processes. ./avc launch fir-benchmark --duration 2 [--run method=eriksson ...]
# The core parameters come from run_config, a RunConfig of the in-process pipeline
# (avc_bringup.graph_params): for the same fields `./avc simulate` gives bit-identical signals.
description: FIR benchmark plant (Eq. 18) + modified FxLMS + online S-hat + driver, lock-step
run_config: {plant: fir-benchmark, frame: 100, duration_s: 2.0}
# cpus: the critical path of a frame (plant -> identifier -> controller -> driver) alternates
# between two cores, so that each node wakes on the core its sender is not busy on (measured:
# +4-5 % frames/s, avc_bringup.launcher.node_cpus); ./avc launch --no-pin ignores it.
nodes:
  - name: plant
    package: gear_plant_sim
    executable: plant_node
    params: [common.yaml, plant.yaml]
    cpus: [0]
    ends_run: true
  - name: controller
    package: anc_controller
    executable: controller_node
    params: [common.yaml, controller.yaml]
    cpus: [0]
  - name: identifier
    package: secondary_path_id
    executable: identifier_node
    params: [common.yaml, identifier.yaml]
    cpus: [1]
  - name: driver
    package: actuator_driver
    executable: driver_node
    params: [common.yaml, driver.yaml]
    cpus: [1]
