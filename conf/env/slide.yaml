# Interactions: [slide]. Fields under task: are densephys.envs.task.TaskConfig fields (defaults there).
name: slide
steps_per_sequence: 9
task:
  interactions: [slide]
  property_sampler: grid
  num_objects: 1
