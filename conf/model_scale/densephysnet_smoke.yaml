# DensePhysNet at scale=smoke (tests: 32x32 input, seconds per run).
channels: 8
num_res_blocks: 1
downsample: 2
action_hidden: [32, 32]
predictor_channels: [8, 8, 8]
memory: evidence           # the cpu default's memory and inputs (conf/model_scale/densephysnet_cpu.yaml),
observed_flow: true        # so that the tests run its code path
push_input: true
flow_head: subpixel
evidence_by_kind: true
