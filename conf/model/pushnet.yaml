# Push-Net-style baseline (paper 4.1): an LSTM over embeddings of (object mask before, action, mask
# after); a head scores whether an action explains the observed outcome, trained against another
# sequence's action at the same step (logistic loss). R_p is the LSTM state, a [hidden] vector
# decoded as it is (densephys.models.PushNetModel); no R_v, no flow.
# Every field of densephys.models.BaselineConfig; per-scale sizes in
# conf/model_scale/pushnet_<scale>.yaml. An unknown key fails, naming it.
name: pushnet
channels: 32                        # channels of the mask-pair conv encoder (then pooled 4x4 -> hidden)
hidden: 128                         # width of the mask and action embeddings and of the LSTM state (R_p)
downsample: 2                       # stride of the encoder's first conv
depth_scale: 0.05                   # unused by this model (it reads segmentation masks, not depth)
