# DensePhysNet (Xu et al., RSS 2019): every field of densephys.models.DensePhysNetConfig, its type
# and its default (the paper's) come from the dataclass (registered as densephys_schema/model_densephysnet);
# the scale files override sizes (conf/model_scale/densephysnet_<scale>.yaml), the command line any
# field (model.<field>=...). An unknown key or a value of the wrong type fails, naming the field.
defaults:
  - /densephys_schema/model_densephysnet@_here_
  - _self_
name: densephysnet
image_size: ['${oc.select:env.task.resolution,64}', '${oc.select:env.task.resolution,64}']
