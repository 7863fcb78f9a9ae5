# The Push-Net-style baseline at scale=cpu (64x64 masks). R_p is the 128-d LSTM state.
# 53 MMAC/frame (its training speed: docs/config-history.md).
channels: 32
hidden: 128
downsample: 2              # encoder features 32x32, then pooled to 4x4
