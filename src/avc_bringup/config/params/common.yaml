# Parameters every node of a graph shares (frame size, rate, channel counts): one place.
# use_sim_time: every node's ROS clock follows the plant's /clock (lock-step; header stamps of
# /diagnostics are then simulated time). The nodes' own timers run on the steady wall clock.
/**:
  ros__parameters:
    use_sim_time: true
    frame_size: 100
    fs: 10000.0
    num_references: 1
    num_actuators: 1
    num_errors: 1
