# The inverse-model baseline at scale=smoke (tests: 32x32 input, seconds per run).
channels: 8
downsample: 2
