"""The main job: ``python -m densephys.train env=slide_collide [model=densephysnet]`` (hydra).

Collects the env's datasets if missing, trains the model, validates, probes and reports, in the
run folder ``runs/<env>-<scale>/<model>-e<epochs>-s<seed>/``; rerunning resumes. The pipeline
and its stages are :mod:`densephys.training.pipeline`; run folders and checkpoints :mod:`densephys.training.folders`.
On several processes: ``torchrun --nproc_per_node=N -m densephys.train ...``
(:mod:`densephys.training.distributed`, docs/distributed.md).
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from densephys.config import ConfigError
from densephys.training import CheckpointError, NonFiniteLossError, RunInUseError, run
from densephys.training.distributed import DistributedError


@hydra.main(version_base="1.3", config_path="pkg://densephys.conf", config_name="config")
def main(cfg: DictConfig) -> None:
    """Entry point of ``python -m densephys.train`` (hydra overrides from the command line)."""
    try:
        run(cfg)
    except (ConfigError, NonFiniteLossError, RunInUseError, CheckpointError, DistributedError) as e:  # one line, no traceback
        print(f"ERROR: {e}", file=sys.stderr, flush=True)
        sys.exit(1)


def cli() -> None:
    """``python -m densephys.train`` / ``densephys-train``: a bad override ends it with one line naming it
    (:func:`densephys.overrides.refuse_bad_overrides`), before hydra starts the job."""
    from densephys.overrides import refuse_bad_overrides

    if (code := refuse_bad_overrides(sys.argv[1:])) is not None:
        sys.exit(code)
    main()


if __name__ == "__main__":
    cli()
