# scale=cpu_long: the sizes of scale=cpu
defaults:
  - forward_cpu
  - _self_
