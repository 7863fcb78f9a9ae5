"""The main job: ``python -m densephys.train env=slide_collide [model=densephysnet]`` (hydra).

Collects the env's datasets if missing, trains the model, validates, probes and reports, in the
run folder ``runs/<env>-<scale>/<model>-e<epochs>-s<seed>/``; rerunning resumes. The pipeline
and its stages are :mod:`densephys.training.pipeline`; run folders and checkpoints :mod:`densephys.training.folders`.
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from densephys.training import CheckpointError, NonFiniteLossError, RunInUseError, run


@hydra.main(version_base="1.3", config_path="pkg://densephys.conf", config_name="config")
def main(cfg: DictConfig) -> None:
    """Entry point of ``python -m densephys.train`` (hydra overrides from the command line)."""
    try:
        run(cfg)
    except (NonFiniteLossError, RunInUseError, CheckpointError) as e:
        print(f"ERROR: {e}", file=sys.stderr, flush=True)
        sys.exit(1)


if __name__ == "__main__":
    main()
