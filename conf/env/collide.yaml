# Interactions: [collide]. Fields under task: are densephys.envs.task.TaskConfig fields (defaults there).
name: collide
steps_per_sequence: 9
task:
  interactions: [collide]
  property_sampler: grid
  num_objects: 1
