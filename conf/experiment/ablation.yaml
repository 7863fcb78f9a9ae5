# Action ablation (paper 4.2, Table 2): DensePhysNet trained and probed with each interaction set;
# D_err of friction and mass at the last of 9 steps (same probe as the decoding experiment).
# Keys, defaults and meanings: densephys.config.ExperimentConfig (seeds, results_dir, jobs, ...).
defaults:
  - /densephys_schema/experiment@_here_   # ExperimentConfig: every shared key, its default, its type
  - _self_
name: ablation
title: "Action ablation: D_err of DensePhysNet's R_p per interaction set"
# run_overrides: none (each run at the scale's own budget; see conf/experiment/decoding.yaml)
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
