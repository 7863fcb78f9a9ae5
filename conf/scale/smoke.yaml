# @package _global_
# Tiny: for tests (seconds).
scale:
  name: smoke
  train_sequences: 6
  test_sequences: 4
  steps_per_sequence: 3
env:
  task:
    resolution: 32
    num_train_shapes: 8
    num_test_shapes: 4
