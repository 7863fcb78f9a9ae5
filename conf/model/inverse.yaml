# Inverse-model baseline (paper 4.1): the depth frames before and after a step -> the action's
# parameters (type, direction, speed, side; cross-entropy on the fields that apply). R_p is its
# encoder's feature map of the frame pair (densephys.models.InverseModel); no R_v, no flow.
# Fields, types and defaults: densephys.models.BaselineConfig (densephys_schema/model_inverse;
# `hidden` is Push-Net's and unused here); per-scale sizes in conf/model_scale/inverse_<scale>.yaml.
defaults:
  - /densephys_schema/model_inverse@_here_
  - _self_
name: inverse
