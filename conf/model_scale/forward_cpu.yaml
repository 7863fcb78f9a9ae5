# The forward-model baseline at scale=cpu: DensePhysNet's sizes (model_scale/densephysnet_cpu.yaml),
# so the two differ only in the memory the forward model lacks. 157 MMAC/frame.
channels: 32
num_res_blocks: 4          # paper: 50 (at 160x160: ~50 GMAC/frame, seconds per frame here)
downsample: 2              # features 32x32
memory: paper              # no effect on the outputs (the memory is zero at every step); paper skips
                           # the warp of the unused next state that warp would compute
norm: group                # BatchNorm's eval mode lagged train mode by ~35% EPE (DensePhysNet) here
channels_last: true        # ~10-20% faster on this CPU (python -m densephys.bench model)
