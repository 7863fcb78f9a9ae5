# @package _global_
# Laptop default (2 CPU cores): the whole main job in <= 30 minutes (collection included).
scale:
  name: cpu
  train_sequences: 2000
  test_sequences: 400
  steps_per_sequence: null   # null: the env's steps_per_sequence
env:
  task:
    resolution: 64
model:
  channels: 32
  num_res_blocks: 4
  downsample: 2
  memory: warp
  channels_last: true
train:
  epochs: 6
  batch_size: 32
  num_threads: 2
  eval_batch_size: 50
  log_every: 10
probe:
  train_split: train
  train_sequences: 1000
