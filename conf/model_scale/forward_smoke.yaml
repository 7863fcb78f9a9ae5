# The forward-model baseline at scale=smoke: DensePhysNet's smoke sizes (tests).
channels: 8
num_res_blocks: 1
downsample: 2
action_hidden: [32, 32]
predictor_channels: [8, 8, 8]
