# @package _global_
# Laptop default (2 CPU cores): the whole main job in <= 30 minutes.
scale:
  name: cpu
  train_sequences: 2000
  test_sequences: 400
  steps_per_sequence: null   # null: the env's steps_per_sequence
env:
  task:
    resolution: 64
