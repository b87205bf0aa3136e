# The simulated gearbox (SPEC.md) in lock-step: plant, controller, identifier and driver as four
# processes. ./avc launch gearbox --duration 2 (the step sizes are not tuned here).
description: gearbox plant (SPEC.md) + modified FxLMS + online S-hat + driver, lock-step
nodes:
  - name: plant
    package: gear_plant_sim
    executable: plant_node
    params: [common.yaml, gearbox.yaml, plant.yaml]
    parameters: {plant: gearbox, plant_options: {rpm: 500.0}, duration_s: 2.0,
                 error_subscribers: 2}
    ends_run: true
  - name: controller
    package: anc_controller
    executable: controller_node
    params: [common.yaml, gearbox.yaml, controller.yaml]
  - name: identifier
    package: secondary_path_id
    executable: identifier_node
    params: [common.yaml, gearbox.yaml, identifier.yaml]
  - name: driver
    package: actuator_driver
    executable: driver_node
    params: [common.yaml, gearbox.yaml, driver.yaml]
