# Forward-model baseline (paper 4.1): DensePhysNet with its memory cut, so every step starts from a
# zero memory and R_p knows only the current frame and action (densephys.models.ForwardModel).
# Every field of densephys.models.DensePhysNetConfig, with the paper's defaults as
# conf/model/densephysnet.yaml; per-scale sizes in conf/model_scale/forward_<scale>.yaml (the same
# as DensePhysNet's, for a like-for-like comparison). An unknown key fails, naming it.
name: forward
channels: 32                        # channels of R_v, R_p, R_a; also the number of action kernels
encoder_kernels: [11, 5, 3, 3]      # image encoder convs (BN + ReLU between)
downsample: 1                       # stride of the first encoder conv (1: full-resolution features)
num_res_blocks: 50                  # residual blocks of the aggregator
action_dim: 27                      # densephys.envs.actions.ACTION_VECTOR_DIM
action_hidden: [64, 128, 256, 256, 256, 512]   # action encoder MLP; output layer channels*k*k (800)
kernel_size: 5                      # action kernels of the cross-convolution
predictor_channels: [32, 32, 32]    # motion predictor hidden convs (+ a final conv to 2)
memory: paper                       # unused in effect: the memory is zero at every step
depth_scale: 0.05                   # metres per unit of normalised depth
image_size: ['${oc.select:env.task.resolution,64}', '${oc.select:env.task.resolution,64}']
channels_last: false                # conv memory format (see python -m densephys.bench_model)
norm: batch                         # batch (paper) | group: GroupNorm, the same function in train and eval mode
norm_groups: 8                      # groups of GroupNorm
