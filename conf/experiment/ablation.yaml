# Action ablation (paper 4.2, Table 2): DensePhysNet trained and probed with each interaction set;
# D_err of friction and mass at the last of 9 steps (same probe as the decoding experiment).
name: ablation
title: "Action ablation: D_err of DensePhysNet's R_p per interaction set"
seeds: [0, 1, 2]
results_dir: results
train_missing: true       # false: tabulate the finished runs only (n per row), train nothing
use_records: true         # a run whose folder is gone is taken from results/<scale>/runs/<run_name>.json (same config)
jobs: 1                   # training processes at once (each with cores // jobs threads; logs in <run folder>/train.log)
# (none: the scale's own budget; see conf/experiment/decoding.yaml)
run_overrides: {}
runs:
  - {env: slow_push, model: densephysnet}
  - {env: slide, model: densephysnet}
  - {env: collide, model: densephysnet}
  - {env: slow_push_collide, model: densephysnet}
  - {env: slide_collide, model: densephysnet}
paper:
  slow_push: [8.87, 9.76]
  slide: [4.07, 9.23]
  collide: [6.58, 7.03]
  slow_push_collide: [5.92, 6.75]
  slide_collide: [3.81, 4.24]
