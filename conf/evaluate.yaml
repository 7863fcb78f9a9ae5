# densephys.evaluate: `python -m densephys.evaluate experiment=decoding|ablation|materials|planning|objects|novel_task [overrides]`.
# Overrides that start with `experiment` configure the experiment (conf/experiment/<name>.yaml; its keys,
# their defaults and types: densephys.config.ExperimentConfig and its subclasses, EXPERIMENT_CONFIGS);
# every other override (scale=, train.*, probe.*, workers=, logger.mode=, data_dir=, run_dir=, ...)
# is passed to each training run (conf/config.yaml), which validates it.
defaults:
  - _self_
  - experiment: decoding
