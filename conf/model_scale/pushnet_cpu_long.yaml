# scale=cpu_long: the sizes of scale=cpu
defaults:
  - pushnet_cpu
  - _self_
