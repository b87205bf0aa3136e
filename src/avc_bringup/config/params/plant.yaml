# Plant node (gear_plant_sim/plant_node): the paper's FIR benchmark (Eq. 18), lock-step.
# frame_size and fs come from common.yaml.
/**:
  ros__parameters:
    plant: fir-benchmark
    mode: lockstep
    duration_s: 0.0
    seed: 0
    tone_hz: 500.0
    amplitude: 1.0
    meas_noise_std: 0.0
    match_timeout_s: 30.0
