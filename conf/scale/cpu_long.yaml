# @package _global_
# The cpu scale's model and input (64x64) at the paper's budget of frames: 8000 training sequences
# and 40 epochs (~2.9M frames, 23x scale=cpu): a background job over several sessions on 2 cores
# (rerunning the same command resumes it; train.checkpoint_every keeps a stop's loss small). Its
# results are rows of their own (issue 33's `cpu_long` target), never the laptop default.
# The model sizes are scale=cpu's: conf/model_scale/<model>_cpu_long.yaml include them.
defaults:
  - cpu
  - _self_
scale:
  name: cpu_long
  train_sequences: 8000
  test_sequences: 400
train:
  epochs: 40
