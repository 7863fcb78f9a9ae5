# DensePhysNet at scale=cpu (2 CPU cores, 64x64 input); merged into `model` after
# conf/model/densephysnet.yaml and conf/scale/cpu.yaml (see the defaults of conf/config.yaml).
channels: 32
num_res_blocks: 4          # paper: 50 (at 160x160: ~50 GMAC/frame, seconds per frame here)
downsample: 2              # features 32x32
# The memory and the input below are not the paper's; chosen by measurement on 2026-12-17 (docs/notebook.md, "More
# attempts"), 7 epochs at batch 8 (conf/scale/cpu.yaml), seeds 0-1: warp_mean R_p D_err 8.01 / 7.92 and
# 8.50 / 7.77, ridge read-out 5.88 / 6.17 and 6.00 / 6.24 (predict-the-middle 7.29 / 7.56), against warp_both
# 8.71 / 8.29 and 8.63 / 8.23, ridge 6.28 / 6.55 and 6.40 / 6.25. Seeds 0-2 of this default: 8.34 +- 0.29 /
# 7.79 +- 0.12, ridge 5.98 / 6.17. The paper's inputs with the paper's memory,
# the default until 2026-12-17 morning, are `model.memory=warp model.observed_flow=false` (its R_p carried
# neither property: 9.46 +- 0.04 / 8.99 +- 0.28 at batch 16, ridge at the middle). ~167 MMAC/frame, ~20%
# slower per frame than that one (the observed motion's splat and the 2C+1-channel memory).
memory: warp_mean          # the running mean of R_p over the sequence's steps and R_a, both moved with the
                           # object, and the step count, as the next step's memory
observed_flow: true        # the last interaction's observed motion (the env's flow) as two encoder channels
norm: group                # BatchNorm's eval mode lagged train mode by ~35% EPE here
channels_last: true        # ~10-20% faster on this CPU (python -m densephys.bench model)
