# The plant node alone (waits for a driver and subscribers in the same domain: for tests and
# for driving it from a notebook or a rig bridge).
description: plant node only (FIR benchmark, lock-step)
nodes:
  - name: plant
    package: gear_plant_sim
    executable: plant_node
    params: [common.yaml, plant.yaml]
    ends_run: true
