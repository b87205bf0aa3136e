# Parameters every node of a graph shares (frame size, rate, channel counts): one place.
# use_sim_time: false. No node needs the ROS clock: the lock-step nodes are driven by the frames
# (first_sample), their timers run on the steady wall clock, and /diagnostics is stamped with the
# simulated time of the node's last joined frame (AvcNode.sim_stamp), which in lock-step is the
# /clock the plant published for it. The plant still publishes /clock (topic contract, bags,
# Foxglove); with use_sim_time:=true a node's ROS clock follows it again, at the price of a
# /clock subscription and a Python callback per frame in every node.
/**:
  ros__parameters:
    use_sim_time: false
    frame_size: 100
    fs: 10000.0
    num_references: 1
    num_actuators: 1
    num_errors: 1
