# Channel counts of the gearbox plant (SPEC.md): I = 6 tacho references (cos/sin of the first
# three mesh harmonics), J = 2 actuators, K = 2 error accelerometers. After common.yaml.
/**:
  ros__parameters:
    num_references: 6
    num_actuators: 2
    num_errors: 2
