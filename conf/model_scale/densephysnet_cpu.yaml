# DensePhysNet at scale=cpu (2 CPU cores, 64x64 input); merged into `model` after
# conf/model/densephysnet.yaml and conf/scale/cpu.yaml (see the defaults of conf/config.yaml).
channels: 32
num_res_blocks: 4          # paper: 50 (at 160x160: ~50 GMAC/frame, seconds per frame here)
downsample: 2              # features 32x32
# The memory and the inputs below are not the paper's (`model.memory=paper model.observed_flow=false
# model.push_input=false` is the paper's network at this size). Since 2026-12-23 the memory is the evidence
# memory with the push as an encoder input: at 2 seeds R_p decoded friction / mass at 7.24 / 7.30 against
# the previous default's (warp_mean, no push input) 8.69 / 7.83, and better at equal wall time too
# (docs/notebook.md, "The push input with the evidence memory, 2 seeds"; docs/config-history.md).
# ~196 MMAC/frame, 1.17x the previous default's training step (python -m densephys.bench model variants=...).
memory: evidence           # R_p is the confidence-weighted mean of every step's evidence, moved with the object
observed_flow: true        # the last interaction's observed motion (the env's flow) as two encoder channels
push_input: true           # the last push's type and speed as broadcast encoder channels: the motion's
                           # length tells friction only beside the speed that caused it
norm: group                # BatchNorm's eval mode lagged train mode by ~35% EPE here
channels_last: true        # ~10-20% faster on this CPU (python -m densephys.bench model)
