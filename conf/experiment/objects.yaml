# More objects (paper 4.4): DensePhysNet trained on 2-object scenes (19 interactions), each
# object's friction and mass decoded from its own bounding box in test scenes of novel shapes with
# 2, 3 and 4 objects (densephys.experiments.objects).
name: objects
title: "More objects: D_err per object, trained on 2 objects"
seeds: [0, 1, 2]
results_dir: results
use_records: true         # a run whose folder is gone is taken from results/<scale>/runs/<run_name>.json, when it
                          # holds this experiment's numbers for the same record_products settings (below)
record_products: [counts]
train_missing: true       # false: use the finished runs only (n per row), train nothing
jobs: 1
run_overrides:
  # the paper: 5000 train and 500 test sequences per count. At the cpu scale, sized as the
  # materials experiment (also 19 steps): 500 train sequences (9500 frames an epoch), 200 test
  # sequences per count, batches of 8 sequences, 14 epochs: ~40 min a run on 1 of 2 cores
  cpu: [scale.train_sequences=500, scale.test_sequences=200, probe.per_step=false, train.epochs=14]
  smoke: [probe.per_step=false]
runs:
  - {env: two_objects, model: densephysnet}
counts: [2, 3, 4]
paper:                    # D_err per object (friction, mass), Table 3
  2: [4.02, 4.57]
  3: [4.48, 5.04]
  4: [4.59, 5.41]
