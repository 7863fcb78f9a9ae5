# densephys: root config. Compose with e.g. `python -m densephys.train env=slide_collide scale=cpu`.
# The composed config is in struct mode: overriding a key that does not exist fails, naming it.
defaults:
  - /densephys_schema/train@train   # densephys.config.TrainConfig: every field, its default, its type
  - /densephys_schema/probe@probe   # densephys.config.ProbeConfig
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

# train and probe: every field, its default and its meaning is in densephys.config.TrainConfig /
# ProbeConfig (the schemas listed in the defaults above); the scale files set the sizes. E.g.
# train.epochs=14 train.lr_schedule=cosine probe.curve=true

hydra:
  run:
    dir: ${run_dir}/${run_name}/hydra/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: ${run_dir}/hydra/multirun_${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
