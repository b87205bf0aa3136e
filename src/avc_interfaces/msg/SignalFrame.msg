# One frame of N samples of C channels of a sampled signal (SI units: m/s^2, N, A, V).
#
# header.stamp is the time of the first sample (simulated time in lock-step mode);
# header.frame_id names the rig or plant the samples come from.
std_msgs/Header header

# Index of the first sample, counting from 0 at the start of the run. Frames are joined by
# this index, never by arrival order.
uint64 first_sample

# Sample rate [Hz].
float64 sample_rate

# Number of channels C; data holds N * C values.
uint32 channels

# Optional channel names (empty, or exactly C entries), e.g. "s3", "a1", "e_w/s3".
string[] channel_names

# Samples, row-major (sample, channel): data[n * C + c].
float64[] data
