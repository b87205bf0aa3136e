rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    avc/domain_id: '26'
    avc/graph: '"fir-benchmark"'
    avc/node_parameters: '{"plant": {"frame_size": 100, "fs": 10000.0, "plant": "fir-benchmark",
      "mode": "lockstep", "duration_s": 1.0, "plant_options": {"seed": 15793235383387715774},
      "reference_subscribers": 2, "error_subscribers": 2, "disturbance_subscribers":
      1, "drive_publishers": 1, "tone_hz": 500.0, "amplitude": 1.0, "ref_noise_std":
      0.0, "meas_noise_std": 0.0, "ack_timeout_s": 10.0}, "controller": {"frame_size":
      100, "fs": 10000.0, "num_references": 1, "num_actuators": 1, "num_errors": 1,
      "s_hat_taps": 32, "control_subscribers": 3, "method": "modified", "taps_w":
      32, "taps_q": 32, "mu_w": 0.01, "mu_q": 0.5, "q_control": true, "q_method":
      "ls", "q_memory": 1000.0, "q_reg": 1e-05, "normalize_q": true, "leak_w": 0.0,
      "leak_q": 0.0, "normalized": false, "norm_eps": 1e-06, "decentralized": false,
      "gate": true, "gate_ratio": 0.02, "gate_tau": 50, "watchdog_factor": 2.0, "adapt_after":
      0}, "identifier": {"frame_size": 100, "fs": 10000.0, "num_actuators": 1, "num_errors":
      1, "probe_subscribers": 2, "error_w_subscribers": 2, "estimate_subscribers":
      2, "taps": 32, "mu_s": 0.5, "probe": "energy", "probe_variance": 0.001, "energy_ref":
      1.0, "gain_min": 0.0, "gain_max": 1.0, "gate": true, "gate_ratio": 0.02, "gate_tau":
      50, "watchdog_factor": 2.0, "track_factor": 0.01, "normalize_probe": true, "probe_floor":
      0.01, "use_q": true, "leak_s": 0.0, "decentralized": false, "preid_samples":
      0, "seed": 6195319269190327588}, "driver": {"frame_size": 100, "fs": 10000.0,
      "num_actuators": 1, "num_errors": 1, "drive_subscribers": 2, "force_limit":
      200.0, "current_limit": 10.0, "slew_rate": 0.0, "ramp_time_s": 0.05, "watchdog_timeout_s":
      0.0}}'
    avc/published: '{"plant/reference": 100, "plant/error": 100, "plant/disturbance":
      100, "anc/control": 100, "spid/probe": 101, "spid/error_w": 100, "actuator/drive":
      100, "spid/estimate": 101}'
    avc/run: '{"plant": "fir-benchmark", "method": "modified", "fs": 10000.0, "frame":
      100, "duration_s": 1.0, "preid_s": 0.0, "seed": 0, "taps": 32, "taps_w": null,
      "taps_q": null, "mu_w": 0.01, "mu_q": null, "mu_s": 0.5, "probe_variance": 0.001,
      "normalized": false, "leak_w": 0.0, "tone_hz": 500.0, "harmonics": [], "ref_noise_std":
      0.0, "meas_noise_std": 0.0, "change_at_s": null, "change": "sign-flip", "decentralized":
      false, "speed_steps": [], "plant_options": {}, "controller_options": {}, "identifier_options":
      {}}'
  duration:
    nanoseconds: 1000000000
  files:
  - duration:
      nanoseconds: 1000000000
    message_count: 991
    path: bag.mcap
    starting_time:
      nanoseconds_since_epoch: 0
  message_count: 991
  relative_file_paths:
  - bag.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 0
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 100
    topic_metadata:
      name: /plant/reference
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1000
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: avc_interfaces/msg/SignalFrame
      type_description_hash: 
        RIHS01_c055efa4c064e69ac358f4ef3fc22ca34fe8c3dfede78d092b81d799ffbb7696
  - message_count: 100
    topic_metadata:
      name: /plant/error
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1000
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: avc_interfaces/msg/SignalFrame
      type_description_hash: 
        RIHS01_c055efa4c064e69ac358f4ef3fc22ca34fe8c3dfede78d092b81d799ffbb7696
  - message_count: 100
    topic_metadata:
      name: /plant/disturbance
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1000
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: avc_interfaces/msg/SignalFrame
      type_description_hash: 
        RIHS01_c055efa4c064e69ac358f4ef3fc22ca34fe8c3dfede78d092b81d799ffbb7696
  - message_count: 100
    topic_metadata:
      name: /anc/control
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1000
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: avc_interfaces/msg/SignalFrame
      type_description_hash: 
        RIHS01_c055efa4c064e69ac358f4ef3fc22ca34fe8c3dfede78d092b81d799ffbb7696
  - message_count: 101
    topic_metadata:
      name: /spid/probe
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1000
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: avc_interfaces/msg/SignalFrame
      type_description_hash: 
        RIHS01_c055efa4c064e69ac358f4ef3fc22ca34fe8c3dfede78d092b81d799ffbb7696
  - message_count: 100
    topic_metadata:
      name: /spid/error_w
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1000
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: avc_interfaces/msg/SignalFrame
      type_description_hash: 
        RIHS01_c055efa4c064e69ac358f4ef3fc22ca34fe8c3dfede78d092b81d799ffbb7696
  - message_count: 100
    topic_metadata:
      name: /actuator/drive
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1000
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: avc_interfaces/msg/SignalFrame
      type_description_hash: 
        RIHS01_c055efa4c064e69ac358f4ef3fc22ca34fe8c3dfede78d092b81d799ffbb7696
  - message_count: 101
    topic_metadata:
      name: /spid/estimate
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1000
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: avc_interfaces/msg/SecondaryPath
      type_description_hash: 
        RIHS01_9a476706115be6e6afefa83824ca53dda59d00eeb088205ca63f340c40ec19a0
  - message_count: 13
    topic_metadata:
      name: /diagnostics
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1000
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: diagnostic_msgs/msg/DiagnosticArray
      type_description_hash: 
        RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e
  - message_count: 101
    topic_metadata:
      name: /clock
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1000
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: rosgraph_msgs/msg/Clock
      type_description_hash: 
        RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564
  - message_count: 10
    topic_metadata:
      name: /monitor/attenuation_db
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1000
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: std_msgs/msg/Float64
      type_description_hash: 
        RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a
  - message_count: 10
    topic_metadata:
      name: /monitor/clipped_samples
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1000
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: std_msgs/msg/Float64
      type_description_hash: 
        RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a
  - message_count: 10
    topic_metadata:
      name: /monitor/error_power_db
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1000
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: std_msgs/msg/Float64
      type_description_hash: 
        RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a
  - message_count: 11
    topic_metadata:
      name: /monitor/missed_frames
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1000
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: std_msgs/msg/Float64
      type_description_hash: 
        RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a
  - message_count: 10
    topic_metadata:
      name: /monitor/probe_gain
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1000
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: std_msgs/msg/Float64
      type_description_hash: 
        RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a
  - message_count: 10
    topic_metadata:
      name: /monitor/s_hat_norm
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1000
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: std_msgs/msg/Float64
      type_description_hash: 
        RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a
  - message_count: 10
    topic_metadata:
      name: /monitor/w_norm
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1000
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: std_msgs/msg/Float64
      type_description_hash: 
        RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a
  - message_count: 1
    topic_metadata:
      name: /plant/true_path
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1000
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: avc_interfaces/msg/SecondaryPath
      type_description_hash: 
        RIHS01_9a476706115be6e6afefa83824ca53dda59d00eeb088205ca63f340c40ec19a0
  - message_count: 3
    topic_metadata:
      name: /rosout
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1000
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: rcl_interfaces/msg/Log
      type_description_hash: 
        RIHS01_e28ce254ca8abc06abf92773b74602cdbf116ed34fbaf294fb9f81da9f318eac
  version: 9
