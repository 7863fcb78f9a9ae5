# The novel collision task (paper 4.4): explore an object at the workspace centre, decode its
# friction and mass with the decoding experiment's decoders, choose the auxiliary cube's mass and
# speed by simulating its hit in SAPIEN with the decoded properties, score the hit with the true
# ones (densephys.experiments.novel_task). The slide + collide runs are the decoding experiment's;
# the slide-only DensePhysNet is the ablation's slide run.
# Keys, defaults and meanings: densephys.config.ExperimentConfig (seeds, results_dir, jobs, ...),
# this experiment's own keys: densephys.config.NovelTaskExperimentConfig.
defaults:
  - /densephys_schema/experiment_novel_task@_here_   # NovelTaskExperimentConfig: every key, its type
  - _self_
name: novel_task
title: "Novel task: distance of the object from the target after the chosen cube hit"
# a run record is used only when it holds this experiment's numbers for the same values of these keys
record_products: [trials, interactions, target_range, seed, by_scale]
runs:
  - {env: slide_collide, model: densephysnet}
  - {env: slide, model: densephysnet}
  - {env: slide_collide, model: inverse}
  - {env: slide_collide, model: pushnet}
trials: 100
interactions: 7           # the representation is read after this many interactions (one more is executed)
target_range: null        # [near, far] metres north of the object; null: the grid's reach on a prior-mean object
seed: 2000                # episode seed of trial i: seed + i
by_scale:                 # per-scale replacements of the settings above
  smoke: {trials: 2, interactions: 2}
# paper: the default {} (no numbers of the paper beside ours)
