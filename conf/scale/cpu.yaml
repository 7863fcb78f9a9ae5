# @package _global_
# Laptop default (2 CPU cores). Aimed at the whole main job in <= 30 minutes, collection included;
# NOT met today: on the physics of 2026-12-16 a run took 2384 s (collection 125 s, 7 epochs 1744 s at
# 72 frames/s on one thread, probe 616 s) with another job beside it (README; the speed issue owns it).
# The figures below are of an earlier configuration:
# Chosen by measurement on a 2-core Xeon (see src/densephys/train.py and the run's report.md):
# collection ~100 interactions/s with 2 workers (2000 + 400 sequences of 9: ~4 min); training
# ~125 frames/s for this model (157 MMAC/frame, 64x64 input, 32x32 features), so one epoch of
# 2000 x 9 frames is ~140 s; 7 epochs + validation + probe keep the job near 22-24 minutes on an
# idle machine. A second CPU-heavy process on the same 2 cores slows training 2-5x (OpenMP
# threads spin-waiting): then set train.num_threads=1.
# The model sizes of this scale are per model: conf/model_scale/<model>_cpu.yaml.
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
  batch_size: 16             # paper: 32. Measured here at equal compute (7 epochs): batch 16 reached
                             # val EPE ratio 0.38 and R_p friction D_err 5.4 vs 0.40 and 6.5 with 32
                             # (twice the optimizer steps at the same frames/s; one seed each, on a
                             # 64x64 dataset of an earlier camera with a 12% narrower view)
  num_threads: 2
  val_sequences: 200         # per-epoch validation on half the test split; the final one uses all
  eval_batch_size: 50
  log_every: 10
probe:
  train_split: train         # as the paper: fit on train-split sequences, score on the test split
  train_sequences: 1000
  pool: 4
  per_step_reps: [R_p]       # per-step decoders cost ~8 s per step and representation
