# Interactions: [slow_push]. Fields under task: are densephys.envs.config.TaskConfig fields (defaults there).
defaults:
  - /densephys_schema/task@task   # TaskConfig: every field, its default, its type
  - _self_
name: slow_push
steps_per_sequence: 9
task:
  interactions: [slow_push]
  property_sampler: grid
  num_objects: 1
