# Interactions: [slow_push, collide]. Fields under task: are densephys.envs.task.TaskConfig fields (defaults there).
name: slow_push_collide
steps_per_sequence: 9
task:
  interactions: [slow_push, collide]
  property_sampler: grid
  num_objects: 1
