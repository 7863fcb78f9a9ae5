# The inverse-model baseline at scale=cpu (64x64 input). Its R_p is a feature map of the same
# size as DensePhysNet's here (32 channels at 32x32), so the probe's bounding-box features have
# the same 32 x pool x pool size. Measured: 53 MMAC/frame, ~125 training frames/s with 1 thread
# while another training job held the other core (DensePhysNet: ~60 in the same conditions).
channels: 32
downsample: 2              # features 32x32
