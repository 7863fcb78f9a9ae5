# The novel collision task (paper 4.4): explore an object at the workspace centre, decode its
# friction and mass with the decoding experiment's decoders, choose the auxiliary cube's mass and
# speed by simulating its hit in SAPIEN with the decoded properties, score the hit with the true
# ones (densephys.experiments.novel_task). The slide + collide runs are the decoding experiment's;
# the slide-only DensePhysNet is the ablation's slide run.
name: novel_task
title: "Novel task: distance of the object from the target after the chosen cube hit"
seeds: [0, 1, 2]
results_dir: results
use_records: true         # a run whose folder is gone is taken from results/<scale>/runs/<run_name>.json, when it
                          # holds this experiment's numbers for the same record_products settings (below)
record_products: [trials, interactions, target_range, seed, by_scale]
train_missing: true       # false: use the finished runs only (n per row), train nothing
reuse_trials: true        # keep each trial in <run_dir>/experiments/<name>-<scale>/trials-*.pt; a rerun resumes
jobs: 1
run_overrides: {}
runs:
  - {env: slide_collide, model: densephysnet}
  - {env: slide, model: densephysnet}
  - {env: slide_collide, model: inverse}
  - {env: slide_collide, model: pushnet}
trials: 100
interactions: 7           # the representation is read after this many interactions (one more is executed)
target_range: null        # [near, far] metres north of the object; null: the grid's reach on a prior-mean object
seed: 2000                # episode seed of trial i: seed + i
by_scale:
  smoke: {trials: 2, interactions: 2}
paper: {}
