# DensePhysNet at scale=cpu (2 CPU cores, 64x64 input); merged into `model` after
# conf/model/densephysnet.yaml and conf/scale/cpu.yaml (see the defaults of conf/config.yaml).
channels: 32
num_res_blocks: 4          # paper: 50 (at 160x160: ~50 GMAC/frame, seconds per frame here)
downsample: 2              # features 32x32
# The memory and the input below are not the paper's; measured 2026-12-17 (README, "More attempts"), 7 epochs,
# seeds 0-2: R_p D_err 8.93 +- 0.49 / 8.69 +- 0.39 and a ridge read-out of 6.6 / 6.8 bins (predict-the-middle
# 7.3 / 7.6), against memory=warp without observed flow (the default until 2026-12-17, every table of the
# README measured before that date): 9.46 +- 0.04 / 8.99 +- 0.28 and a ridge read-out at the middle (its R_p
# carried neither property). That model is `model.memory=warp model.observed_flow=false`. ~167 MMAC/frame;
# it trains ~20% slower per frame than that one (the observed motion's splat and the 2C-channel memory).
memory: warp_both          # R_p and R_a of a step, both moved with the object, as the next step's memory
observed_flow: true        # the last interaction's observed motion (the env's flow) as two encoder channels
norm: group                # BatchNorm's eval mode lagged train mode by ~35% EPE here
channels_last: true        # ~10-20% faster on this CPU (python -m densephys.bench_model)
