# Material classification (paper 4.1): plastic / wood / metal, 19 interactions per sequence.
defaults:
  - /densephys_schema/task@task   # TaskConfig: every field, its default, its type
  - _self_
name: materials
steps_per_sequence: 19
task:
  interactions: [slide, collide]
  property_sampler: materials
  num_objects: 1
