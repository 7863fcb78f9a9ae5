# Exploration that reveals friction and mass fastest (issue 35, beyond the paper): random against
# information-seeking interactions, each read by a Bayesian ideal observer (the simulator itself)
# and by the trained DensePhysNet's R_p decoders (the learned belief), D_err per step; and
# downstream, the novel task and slide to target after 3 information-seeking interactions against 3 and 7 random ones
# (densephys.experiments.exploration). The run is the decoding experiment's slide + collide
# DensePhysNet (reused when finished).
# Keys, defaults and meanings: densephys.config.ExperimentConfig (seeds, results_dir, jobs, ...),
# this experiment's own keys: densephys.config.ExplorationExperimentConfig.
defaults:
  - /densephys_schema/experiment_exploration@_here_   # ExplorationExperimentConfig: every key, its type
  - _self_
name: exploration
title: "Exploration: D_err of friction and mass after k random or information-seeking interactions"
use_records: false        # its trials need the trained model (it reads R_p), which a run record does not hold
runs:
  - {env: slide_collide, model: densephysnet}
objects: 100              # trials: one object of a novel shape each, grid properties
steps: 8                  # interactions per exploration
seed: 2000                # episode seed of trial i: seed + i
candidates: 12            # interactions scored per information-seeking step (collisions always among them)
samples: 12               # belief samples simulated per candidate
stride: 2                 # the ideal observer simulates every stride-th grid bin (and the last), interpolates the rest
downstream: true          # the novel task and slide to target after 3 information-seeking against 3 and 7 random interactions
by_scale:                 # per-scale replacements of the settings above
  smoke: {objects: 2, steps: 2, candidates: 2, samples: 2, stride: 29}
# paper: the default {} (the paper explores at random only)
