# scale=cpu_long: the sizes of scale=cpu
defaults:
  - inverse_cpu
  - _self_
