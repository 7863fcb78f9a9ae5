# @package _global_
# Tiny: for tests (the whole main job in seconds, collection included).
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
model:
  channels: 8
  num_res_blocks: 1
  downsample: 2
  action_hidden: [32, 32]
  predictor_channels: [8, 8, 8]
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
