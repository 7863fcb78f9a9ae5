# DensePhysNet (Xu et al., RSS 2019). Every field of densephys.models.DensePhysNetConfig, with the
# paper's defaults; the scale files override sizes (conf/scale/cpu.yaml). An unknown key fails,
# naming it (the config is in struct mode and the node is checked against the dataclass).
name: densephysnet
channels: 32                        # channels of R_v, R_p, R_a; also the number of action kernels
encoder_kernels: [11, 5, 3, 3]      # image encoder convs (BN + ReLU between)
downsample: 1                       # stride of the first encoder conv (1: full-resolution features)
num_res_blocks: 50                  # residual blocks of the aggregator
action_dim: 27                      # densephys.envs.actions.ACTION_VECTOR_DIM
action_hidden: [64, 128, 256, 256, 256, 512]   # action encoder MLP; output layer channels*k*k (800)
kernel_size: 5                      # action kernels of the cross-convolution
predictor_channels: [32, 32, 32]    # motion predictor hidden convs (+ a final conv to 2)
memory: paper                       # paper: R_a of the previous step as is | warp: moved by the predicted flow
depth_scale: 0.05                   # metres per unit of normalised depth
image_size: ['${oc.select:env.task.resolution,64}', '${oc.select:env.task.resolution,64}']
channels_last: false                # conv memory format (see python -m densephys.bench_model)
norm: batch                         # batch (paper) | group: GroupNorm, the same function in train and eval mode
norm_groups: 8                      # groups of GroupNorm
object_weight: 1.0                  # flow-loss weight of object pixels (background 1); 1.0: the paper's plain MSE
