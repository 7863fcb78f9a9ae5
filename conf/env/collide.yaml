# Interactions: [collide]. Fields under task: are densephys.envs.config.TaskConfig fields (defaults there).
defaults:
  - /densephys_schema/task@task   # TaskConfig: every field, its default, its type
  - _self_
name: collide
steps_per_sequence: 9
task:
  interactions: [collide]
  property_sampler: grid
  num_objects: 1
