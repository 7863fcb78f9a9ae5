# Property decoding (paper 4.2, Table 1): 30-way linear decoders of friction and mass on
# bounding-box features at the last of 9 steps, single object, novel test shapes; DensePhysNet
# (R_p, and R_v as the no-interaction baseline) against the forward, inverse and Push-Net-style
# baselines, all trained by densephys.train on the same data. Also D_err after each step.
# Keys, defaults and meanings: densephys.config.ExperimentConfig (seeds, results_dir, jobs, ...).
defaults:
  - /densephys_schema/experiment@_here_   # ExperimentConfig: every shared key, its default, its type
  - _self_
name: decoding
title: "Property decoding: D_err of friction and mass (30 bins), last step"
# run_overrides: none: each run is the main job of its env and model at the scale's own budget
# (fewer epochs are not a cheaper equivalent: R_p's D_err rises; docs/config-history.md)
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
