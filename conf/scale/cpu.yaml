# @package _global_
# Laptop default (2 CPU cores). The whole main job in <= 30 minutes (goal 20), collection included
# (`bash scripts/run.sh`; timings in docs/config-history.md). A second CPU-heavy process on the same
# 2 cores slows training 2-5x (OpenMP threads spin-waiting): then set train.num_threads=1.
# train.amp=bf16 trains ~1.3x faster on a CPU with AMX (python -m densephys.bench model); the
# default stays float32, the precision every run of the suite was trained in.
# The model sizes of this scale are per model: conf/model_scale/<model>_cpu.yaml.
# Resolution 64: 96x96 costs 2.25x per frame and decoded no better at equal wall time
# (docs/config-history.md, docs/notebook.md).
scale:
  name: cpu
  train_sequences: 2000
  test_sequences: 400
  steps_per_sequence: null   # null: the env's steps_per_sequence (9)
env:
  task:
    resolution: 64
train:
  epochs: 7
  batch_size: 8              # paper: 32. 8: twice the optimizer steps of 16 at about the same frames/s,
                             # better R_p at 2 seeds (docs/notebook.md "More attempts"; docs/config-history.md)
  num_threads: 2
  val_sequences: 200         # per-epoch validation on half the test split; the final one uses all
  eval_batch_size: 50
  log_every: 10
probe:
  train_split: train         # as the paper: fit on train-split sequences, score on the test split
  train_sequences: 1000
  pool: 4
  per_step_reps: [R_p]       # per-step decoders cost ~8 s per step and representation
