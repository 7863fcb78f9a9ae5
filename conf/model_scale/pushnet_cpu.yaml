# The Push-Net-style baseline at scale=cpu (64x64 masks). R_p is the 128-d LSTM state. Measured:
# 53 MMAC/frame, ~240 training frames/s with 1 thread while another training job held the other
# core (DensePhysNet: ~60 in the same conditions).
channels: 32
hidden: 128
downsample: 2              # encoder features 32x32, then pooled to 4x4
