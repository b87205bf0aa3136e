# Driver node (actuator_driver/driver_node): control + probe, force limit.
/**:
  ros__parameters:
    force_limit: 200.0
