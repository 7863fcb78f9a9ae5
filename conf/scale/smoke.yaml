# @package _global_
# Tiny: for tests (the whole main job in seconds, collection included).
# The model sizes of this scale are per model: conf/model_scale/<model>_smoke.yaml.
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
train:
  epochs: 1
  batch_size: 4
  num_threads: 2
  eval_batch_size: 4
  log_every: 1
  flow_examples: 1
probe:
  train_sequences: null
  pool: 2
  max_iter: 200
