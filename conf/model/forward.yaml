# Forward-model baseline (paper 4.1): DensePhysNet with its memory cut, so every step starts from a
# zero memory and R_p knows only the current frame and action (densephys.models.ForwardModel).
# Fields, types and defaults: densephys.models.DensePhysNetConfig (densephys_schema/model_forward);
# per-scale sizes in conf/model_scale/forward_<scale>.yaml (DensePhysNet's, for a like-for-like
# comparison). An unknown key or a value of the wrong type fails, naming the field.
defaults:
  - /densephys_schema/model_forward@_here_
  - _self_
name: forward
image_size: ['${oc.select:env.task.resolution,64}', '${oc.select:env.task.resolution,64}']
