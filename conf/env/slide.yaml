# Interactions: [slide]. Fields under task: are densephys.envs.config.TaskConfig fields (defaults there).
defaults:
  - /densephys_schema/task@task   # TaskConfig: every field, its default, its type
  - _self_
name: slide
steps_per_sequence: 9
task:
  interactions: [slide]
  property_sampler: grid
  num_objects: 1
