# scale=cpu_long: the sizes of scale=cpu
defaults:
  - densephysnet_cpu
  - _self_
