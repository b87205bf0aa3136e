# The paper's FIR benchmark (Sec. 4.3, Eq. 18) in lock-step: plant, controller, identifier and
# driver as four processes. ./avc launch fir-benchmark --duration 2
description: FIR benchmark plant (Eq. 18) + modified FxLMS + online S-hat + driver, lock-step
nodes:
  - name: plant
    package: gear_plant_sim
    executable: plant_node
    params: [common.yaml, plant.yaml]
    parameters: {duration_s: 2.0, error_subscribers: 2}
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
