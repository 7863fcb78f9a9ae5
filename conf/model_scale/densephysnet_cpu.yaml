# DensePhysNet at scale=cpu (2 CPU cores, 64x64 input); merged into `model` after
# conf/model/densephysnet.yaml and conf/scale/cpu.yaml (see the defaults of conf/config.yaml).
channels: 32
num_res_blocks: 4          # paper: 50 (at 160x160: ~50 GMAC/frame, seconds per frame here)
downsample: 2              # features 32x32
# The memory and the input below are not the paper's: with them R_p decoded both properties better
# than with warp_both, and than with the paper's memory and inputs (`model.memory=warp
# model.observed_flow=false`, the previous default, whose R_p carried neither property); measurements in
# docs/notebook.md ("More attempts") and docs/config-history.md. ~167 MMAC/frame, ~20% slower per
# frame than the paper's memory (the observed motion's splat and the 2C+1-channel memory).
memory: warp_mean          # the running mean of R_p over the sequence's steps and R_a, both moved with the
                           # object, and the step count, as the next step's memory
observed_flow: true        # the last interaction's observed motion (the env's flow) as two encoder channels
norm: group                # BatchNorm's eval mode lagged train mode by ~35% EPE here
channels_last: true        # ~10-20% faster on this CPU (python -m densephys.bench model)
