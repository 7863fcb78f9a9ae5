"""densephys.training: the main job's run machinery.

- :mod:`~densephys.training.pipeline`: the main job (collect, train, validate, probe, report);
- :mod:`~densephys.training.folders`: run folders, checkpoints, config comparison;
- :mod:`~densephys.training.validation`: the validation pass and the representations it extracts;
- :mod:`~densephys.training.logger`: wandb behind a small interface;
- :mod:`~densephys.training.report` and :mod:`~densephys.training.pictures`: ``report.md``, its plots, flow pictures.
"""

from densephys.training.folders import CheckpointError, RunInUseError, load_trained_model, run_folder
from densephys.training.pipeline import NonFiniteLossError, run, thread_limits

__all__ = ["run", "thread_limits", "NonFiniteLossError", "RunInUseError", "CheckpointError", "run_folder",
           "load_trained_model"]
