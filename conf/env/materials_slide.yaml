# Material classification with sliding only (paper 4.1, "R_p trained with sliding only").
defaults:
  - /densephys_schema/task@task   # TaskConfig: every field, its default, its type
  - _self_
name: materials_slide
steps_per_sequence: 19
task:
  interactions: [slide]
  property_sampler: materials
  num_objects: 1
