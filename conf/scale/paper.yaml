# @package _global_
# The paper's configuration (a GPU for training): 160x160, 8000 training sequences.
scale:
  name: paper
  train_sequences: 8000
  test_sequences: 2000
  steps_per_sequence: null
env:
  task:
    resolution: 160
