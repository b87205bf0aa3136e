# Hardware bridge (actuator_driver/bridge_node): a DAQ backend on the plant node's topics,
# free-running. Read after the plant's params files and driver.yaml (GMA current gain) when a
# graph is swapped to hardware: ./avc launch GRAPH --plant hardware --backend NAME.
# Channel lists are YAML text: '' = references on inputs 0..I-1, errors on I..I+K-1, drives on
# outputs 0..J-1. Calibration per channel (a number for all or a list): see docs/HARDWARE.md.
/**:
  ros__parameters:
    backend: loopback
    backend_options: '{io_delay_frames: 2}'   # loopback: drive of frame k acts in frame k + 2
    reference_inputs: ''
    error_inputs: ''
    drive_outputs: ''
    reference_sensitivity: '1.0'   # V per reference unit (tacho / signal generator)
    reference_offset: '0.0'        # V
    error_sensitivity: '0.0102'    # V/(m/s^2): 100 mV/g accelerometers
    error_offset: '0.0'            # V
    amplifier_gain: '1.0'          # A/V, transconductance of the actuator amplifiers
    output_limit_v: 10.0           # DAQ output range +-V (a sound card: 1.0 full scale)
    warmup_frames: 50              # start-up handshake in lock-step (first-call / JIT costs)
    miss_policy: hold
    max_held_frames: 5
