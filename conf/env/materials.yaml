# Material classification (paper 4.1): plastic / wood / metal, 19 interactions per sequence.
name: materials
steps_per_sequence: 19
task:
  interactions: [slide, collide]
  property_sampler: materials
  num_objects: 1
