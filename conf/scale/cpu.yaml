# @package _global_
# Laptop default (2 CPU cores). The whole main job in <= 30 minutes (goal 20), collection included.
# Measured 2026-12-16 from a fresh clone on the idle 2-core Xeon (`bash scripts/run.sh`, docs/notebook.md), with the
# previous default model (memory warp, no observed flow, batch 16): 17.1 min in all -- set-up ~1 min, collection of 2000 + 400 sequences 106 s (2 workers), 7 epochs
# of ~108 s (168 frames/s at 2 threads), probe 66 s. A second CPU-heavy process on the same 2 cores
# slows training 2-5x (OpenMP threads spin-waiting): then set train.num_threads=1.
# train.amp=bf16 trains ~1.3x faster on a CPU with AMX (python -m densephys.bench model); the
# default stays float32, the precision every run of the suite was trained in.
# The model sizes of this scale are per model: conf/model_scale/<model>_cpu.yaml.
# Resolution 64, chosen by measurement (2026-12-16, seed 0, bf16, 7 epochs; docs/notebook.md): 96x96 costs
# 2.25x per frame and gave R_p friction / mass D_err 9.30 / 8.68 against 9.55 / 9.22 at 64x64
# (val EPE ratio 0.263 vs 0.289): no better at equal wall time, and both near chance.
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
  batch_size: 8              # paper: 32. Measured 2026-12-17 at equal frames (7 epochs, docs/notebook.md "More attempts"):
                             # batch 8 against 16, the cpu model with memory warp_both, seeds 0 / 1: R_p D_err
                             # 8.71 / 8.29 and 8.63 / 8.23 against 8.53 / 9.07 and 9.47 / 8.71, ridge read-out
                             # 6.28 / 6.55 and 6.40 / 6.25 against 6.61 / 7.03 and 6.67 / 6.67: twice the
                             # optimizer steps at about the same frames/s (bench model). Earlier (2026-12-15, one
                             # seed, an older camera), batch 16 beat 32 the same way
  num_threads: 2
  val_sequences: 200         # per-epoch validation on half the test split; the final one uses all
  eval_batch_size: 50
  log_every: 10
probe:
  train_split: train         # as the paper: fit on train-split sequences, score on the test split
  train_sequences: 1000
  pool: 4
  per_step_reps: [R_p]       # per-step decoders cost ~8 s per step and representation
