# An FIR estimate S-hat of the secondary paths from J actuators to K error sensors.
std_msgs/Header header

# The estimate is the one in force from sample valid_from on (the first sample of the frame
# after the update that produced it).
uint64 valid_from

# Sample rate [Hz] of the taps.
float64 sample_rate

# Shape (K sensors, J actuators, L taps).
uint32 sensors
uint32 actuators
uint32 taps

# Impulse responses [sensor unit / actuator unit per sample], row-major (k, j, l).
float64[] data
