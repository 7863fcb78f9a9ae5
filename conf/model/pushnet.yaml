# Push-Net-style baseline (paper 4.1): an LSTM over embeddings of (object mask before, action, mask
# after); a head scores whether an action explains the observed outcome, trained against another
# sequence's action at the same step (logistic loss). R_p is the LSTM state, a [hidden] vector
# decoded as it is (densephys.models.PushNetModel); no R_v, no flow.
# Fields, types and defaults: densephys.models.BaselineConfig (densephys_schema/model_pushnet;
# `depth_scale` is unused: it reads masks); per-scale sizes in conf/model_scale/pushnet_<scale>.yaml.
defaults:
  - /densephys_schema/model_pushnet@_here_
  - _self_
name: pushnet
