# Slide to target (paper 4.3): one planned slide of an unknown object of a common or an uncommon
# family, on novel shapes, after 0..7 balanced-random exploration steps; each trained model of the
# decoding experiment plans (densephys.policies.planners), beside two SAPIEN references (true
# properties, prior mean). The runs are the decoding experiment's (reused when finished).
# Keys, defaults and meanings: densephys.config.ExperimentConfig (seeds, results_dir, jobs, ...),
# this experiment's own keys: densephys.config.PlanningExperimentConfig.
defaults:
  - /densephys_schema/experiment_planning@_here_   # PlanningExperimentConfig: every key, its type
  - _self_
name: planning
title: "Slide to target: distance from the target after one planned slide"
use_records: false        # its tables need the trained models (they plan), which a run record does not hold
runs:
  - {env: slide_collide, model: densephysnet}
  - {env: slide_collide, model: forward}
  - {env: slide_collide, model: inverse}
  - {env: slide_collide, model: pushnet}
families: [common, uncommon]
steps: [0, 3, 7]          # exploration steps before the planned slide (one trajectory per trial)
trials: 100               # per family; every trial is planned at every step count
radius: null              # target disc (m); null: the mean distance of the fastest slide on common objects
radius_trials: 20         # episodes that measure it
seed: 1000                # episode seed of trial i: seed + i
demo_trials: 2            # PNG strips (depth frames, target, planned and reached position) of the first trials
by_scale:                 # per-scale replacements of the settings above
  smoke: {trials: 2, steps: [0, 1], radius_trials: 2, demo_trials: 1}
paper:                    # 4.3: common objects, every model ~0.06 m over a mean target distance of ~0.167 m
  common_error_m: 0.06
  mean_target_distance_m: 0.167
