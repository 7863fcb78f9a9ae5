# DensePhysNet at scale=cpu (2 CPU cores, 64x64 input); merged into `model` after
# conf/model/densephysnet.yaml and conf/scale/cpu.yaml (see the defaults of conf/config.yaml).
channels: 32
num_res_blocks: 4          # paper: 50 (at 160x160: ~50 GMAC/frame, seconds per frame here)
downsample: 2              # features 32x32
# The memory, the inputs and the flow head below are not the paper's (`model.memory=paper model.observed_flow=false
# model.push_input=false model.flow_head=bilinear model.evidence_by_kind=false` is the paper's network at this
# size; tests/test_config.py). Since 2026-12-23 the memory is the evidence
# memory with the push as an encoder input: at 2 seeds R_p decoded friction / mass at 7.24 / 7.30 against
# the previous default's (warp_mean, no push input) 8.69 / 7.83, and better at equal wall time too
# (docs/notebook.md, "The push input with the evidence memory, 2 seeds"; docs/config-history.md).
# Since 2026-12-25 the flow head is sub-pixel and the evidence is kept apart by interaction kind (`subkind`):
# at 3 seeds R_p decoded 7.06 ± 0.15 / 5.76 ± 0.03 (friction / mass, mean ± SE) against 7.19 ± 0.05 / 7.09 ± 0.22
# (docs/notebook.md, "`subkind`, 3 seeds: the new cpu default").
# ~198 MMAC/frame (the sub-pixel head adds ~1 %); the evidence memory with the push input cost 1.17x the
# warp_mean default's training step (python -m densephys.bench model variants=...).
memory: evidence           # R_p is the confidence-weighted mean of every step's evidence, moved with the object
observed_flow: true        # the last interaction's observed motion (the env's flow) as two encoder channels
push_input: true           # the last push's type and speed as broadcast encoder channels: the motion's
                           # length tells friction only beside the speed that caused it
flow_head: subpixel        # one flow per input pixel of each 2x2 feature cell (not a bilinear upsampling)
evidence_by_kind: true     # the evidence channels in two halves, fed only after a push / a collision
norm: group                # BatchNorm's eval mode lagged train mode by ~35% EPE here
channels_last: true        # ~10-20% faster on this CPU (python -m densephys.bench model)
