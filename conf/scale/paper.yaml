# @package _global_
# The paper's configuration (a GPU for training): 160x160, 8000 training sequences, the paper's
# model (conf/model/densephysnet.yaml: 32 channels, 50 residual blocks, full-resolution features),
# Adam (0.9, 0.95), lr 1e-3 x 0.9 per epoch, 40 epochs, batch 32; probe fit on 1000 train-split
# sequences and scored on the 2000 test sequences.
scale:
  name: paper
  train_sequences: 8000
  test_sequences: 2000
  steps_per_sequence: null
env:
  task:
    resolution: 160
train:
  epochs: 40
  batch_size: 32
  device: auto
  eval_batch_size: 16
  log_every: 20
probe:
  train_split: train
  train_sequences: 1000
  test_sequences: null
