# The Push-Net-style baseline at scale=smoke (tests: 32x32 masks, seconds per run).
channels: 8
hidden: 16
downsample: 2
