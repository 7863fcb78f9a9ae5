"""Collect the train and test datasets of a config: ``python -m densephys.collect env=slide_collide``.

Resumable (rerun the same command after an interruption) and parallel (``workers=2``).
See :mod:`densephys.data.collect` for the dataset layout.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from densephys.data.splits import collect_splits


@hydra.main(version_base="1.3", config_path="pkg://densephys.conf", config_name="config")
def main(cfg: DictConfig) -> None:
    paths = collect_splits(cfg)
    for split, path in paths.items():
        print(f"{split}: {path}")


if __name__ == "__main__":
    main()
