# DensePhysNet at scale=cpu (2 CPU cores, 64x64 input); merged into `model` after
# conf/model/densephysnet.yaml and conf/scale/cpu.yaml (see the defaults of conf/config.yaml).
# 157 MMAC/frame; ~168 training frames/s on the idle 2-core Xeon at 2 threads (conf/scale/cpu.yaml).
channels: 32
num_res_blocks: 4          # paper: 50 (at 160x160: ~50 GMAC/frame, seconds per frame here)
downsample: 2              # features 32x32
memory: warp               # the memory moves with the object (DESIGN.md section 5)
norm: group                # BatchNorm's eval mode lagged train mode by ~35% EPE here
channels_last: true        # ~10-20% faster on this CPU (python -m densephys.bench_model)
