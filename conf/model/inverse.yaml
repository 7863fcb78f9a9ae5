# Inverse-model baseline (paper 4.1): the depth frames before and after a step -> the action's
# parameters (type, direction, speed, side; cross-entropy on the fields that apply). R_p is its
# encoder's feature map of the frame pair (densephys.models.InverseModel); no R_v, no flow.
# Every field of densephys.models.BaselineConfig; per-scale sizes in
# conf/model_scale/inverse_<scale>.yaml. An unknown key fails, naming it.
name: inverse
channels: 32                        # channels of the conv encoder (11x11, 5x5, 3x3, 3x3; BN + ReLU between) = R_p's
hidden: 128                         # unused by this model (Push-Net's LSTM width); kept: one config class
downsample: 2                       # stride of the first conv (R_p is ceil(H / downsample) square)
depth_scale: 0.05                   # metres per unit of normalised depth (densephys.models.normalize_depth)
