# Property decoding (paper 4.2, Table 1): 30-way linear decoders of friction and mass on
# bounding-box features at the last of 9 steps, single object, novel test shapes; DensePhysNet
# (R_p, and R_v as the no-interaction baseline) against the forward, inverse and Push-Net-style
# baselines, all trained by densephys.train on the same data. Also D_err after each step.
name: decoding
title: "Property decoding: D_err of friction and mass (30 bins), last step"
seeds: [0, 1, 2]           # training seeds (model init, batch order); the datasets are shared
results_dir: results       # tables and figures go to <results_dir>/<scale>/
train_missing: true       # false: tabulate the finished runs only (n per row), train nothing
use_records: true         # a run whose folder is gone is taken from results/<scale>/runs/<run_name>.json (same config)
jobs: 1                   # training processes at once (each with cores // jobs threads; logs in <run folder>/train.log)
# extra overrides of every run, per scale name (then the command line's, which win)
# (none: each run is the main job of its env and model at the scale's own budget; at scale=cpu a
# DensePhysNet or forward run takes ~20 min on 2 cores, inverse / pushnet ~5 min. Fewer epochs
# are not a cheaper equivalent: at 3 epochs R_p's friction D_err was 9.0, at 7 epochs 5.4)
run_overrides: {}
runs:
  - {env: slide_collide, model: densephysnet}
  - {env: slide_collide, model: forward}
  - {env: slide_collide, model: inverse}
  - {env: slide_collide, model: pushnet}
# the paper's simulation numbers (Table 1): friction, mass
paper:
  densephysnet: [3.81, 4.24]
  R_v: [null, null]
  pushnet: [4.67, 6.96]
  inverse: [6.36, 6.87]
  forward: [10.0, 10.0]
  random: [10.0, 10.0]
  middle: [7.5, 7.5]
