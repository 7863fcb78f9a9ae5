# More-objects generalisation: train with 2 objects (19 interactions); test with num_objects=3 or 4.
defaults:
  - /densephys_schema/task@task   # TaskConfig: every field, its default, its type
  - _self_
name: two_objects
steps_per_sequence: 19
task:
  interactions: [slide, collide]
  property_sampler: uniform
  num_objects: 2
