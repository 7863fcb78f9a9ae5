# More objects (paper 4.4): DensePhysNet trained on 2-object scenes (19 interactions), each
# object's friction and mass decoded from its own bounding box in test scenes of novel shapes with
# 2, 3 and 4 objects (densephys.experiments.objects).
# Keys, defaults and meanings: densephys.config.ExperimentConfig (seeds, results_dir, jobs, ...),
# this experiment's own keys: densephys.config.ObjectsExperimentConfig.
defaults:
  - /densephys_schema/experiment_objects@_here_   # ObjectsExperimentConfig: every key, its type
  - _self_
name: objects
title: "More objects: D_err per object, trained on 2 objects"
# a run record is used only when it holds this experiment's numbers for the same values of these keys
record_products: [counts]
run_overrides:
  # the paper: 5000 train and 500 test sequences per count. At the cpu scale, sized as the
  # materials experiment (also 19 steps): 500 train sequences (9500 frames an epoch), 200 test
  # sequences per count, batches of 8 sequences, 14 epochs
  cpu: [scale.train_sequences=500, scale.test_sequences=200, probe.per_step=false, train.epochs=14]
  smoke: [probe.per_step=false]
runs:
  - {env: two_objects, model: densephysnet}
counts: [2, 3, 4]
paper:                    # D_err per object (friction, mass), Table 3
  2: [4.02, 4.57]
  3: [4.48, 5.04]
  4: [4.59, 5.41]
