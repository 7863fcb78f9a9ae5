# The inverse-model baseline at scale=cpu (64x64 input). Its R_p is a feature map of the same
# size as DensePhysNet's here (32 channels at 32x32), so the probe's bounding-box features have
# the same 32 x pool x pool size. 53 MMAC/frame (its training speed: docs/config-history.md).
channels: 32
downsample: 2              # features 32x32
