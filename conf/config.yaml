# densephys: root config. Compose with e.g. `python -m densephys.train env=slide_collide scale=cpu`.
# The composed config is in struct mode: overriding a key that does not exist fails, naming it.
defaults:
  - _self_
  - env: slide_collide
  - model: densephysnet   # densephysnet | forward | inverse | pushnet (densephys.models.available_models())
  - logger: wandb
  - scale: cpu            # a scale may override train / probe / env fields
  # Per-model sizes of a scale: conf/model_scale/<model>_<scale>.yaml, merged into `model` last (so
  # over conf/model/<model>.yaml; a command-line model.channels=16 still wins). Hydra interpolates
  # the two group choices in the defaults list; `optional`: a pair without a file (scale=paper)
  # keeps conf/model/<model>.yaml as it is. Model sizes do not live in conf/scale/*.yaml, whose
  # `model:` keys would have to exist in every model's config (struct mode).
  - optional model_scale@model: ${model}_${scale}

# where datasets and runs live (relative to the working directory)
data_dir: data
run_dir: runs
# the run folder is <run_dir>/<run_name>: checkpoint.pt, metrics.json, report.md, wandb/, hydra/.
# The default name describes the run (the evaluation suite finds runs by it); rerunning with a
# larger train.epochs under the old name extends that run: run_name=<old name> train.epochs=N
run_name: ${env.name}-${scale.name}/${model.name}-e${train.epochs}-s${train.seed}
# dataset seed (the test split uses seed + 1)
seed: 0
# env processes for collection
workers: 2
# python -m densephys.collect verify=true: check the datasets' sizes and checksums, collect nothing
verify: false

# training (densephys.train.TrainConfig; the scale files set the sizes)
train:
  epochs: 10
  batch_size: 32          # whole sequences per batch (paper: 32)
  lr: 1.0e-3              # Adam (paper)
  lr_decay: 0.9           # x per epoch (paper; lr_schedule=exponential)
  lr_schedule: exponential # exponential (paper) | cosine: anneals to lr_min within train.epochs
  lr_min: 0.0
  betas: [0.9, 0.95]      # (paper)
  weight_decay: 0.0
  grad_clip: null         # max gradient norm, null: off
  num_threads: null       # torch CPU threads, null: torch's default
  device: auto            # auto | cpu | cuda
  amp: "off"              # off | bf16: bfloat16 autocast of the training forward (CUDA, or a CPU with AMX)
  seed: 0                 # model init and batch order
  max_train_sequences: null
  val_sequences: null     # test sequences validated after each epoch (null: all)
  eval_batch_size: 32
  log_every: 10           # steps between logged training losses
  checkpoint_every: 50    # optimizer steps between checkpoints within an epoch (null: epoch ends only)
  flow_examples: 3        # test sequences drawn (every step) in flow_examples.png
  progress: true          # tqdm bars
  stream_data: false      # true: read the datasets batch by batch from disk (paper scale), not into RAM
  debug_nan_at_step: null # TEST HOOK: the loss at this global step becomes NaN (checks the NaN stop)

# the property-decoding probe at the end of every run (densephys.train.ProbeConfig)
probe:
  enabled: true
  train_split: train      # train: fit on train-split sequences, score on the test split | test: split the test split
  train_sequences: 1000   # decoders are fit on the first this many sequences (null: all)
  test_sequences: null    # test-split sequences scored (null: all)
  test_fraction: 0.5      # train_split=test only: the part of the test split scored
  pool: 4                 # bounding-box features: channels x pool x pool
  C: 1.0                  # inverse L2 strength of the logistic regressions
  max_iter: 2000
  per_step: true          # also D_err after each step 0..T-1 (one decoder per step)
  per_step_reps: [R_p, R_v]
  curve: false            # also probe after every epoch: fit on curve_train_sequences train sequences, scored on the
                          # epoch's validation sequences (train.val_sequences of the test split); history.json, report
  curve_train_sequences: 500
  curve_reps: [R_p, R_m]  # R_m: the memory's own state (DensePhysNet)
  curve_per_step: true

hydra:
  run:
    dir: ${run_dir}/${run_name}/hydra/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: ${run_dir}/hydra/multirun_${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
