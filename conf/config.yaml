# densephys: root config. Compose with e.g. `python -m densephys.train env=slide_collide scale=cpu`.
defaults:
  - _self_
  - env: slide_collide
  - scale: cpu

# where datasets and runs live (relative to the working directory)
data_dir: data
run_dir: runs
# dataset seed (the test split uses seed + 1)
seed: 0
# env processes for collection
workers: 2

hydra:
  run:
    dir: ${run_dir}/hydra/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: ${run_dir}/hydra/multirun_${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
