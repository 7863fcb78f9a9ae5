"""Collect the train and test datasets of a config: ``python -m densephys.collect env=slide_collide``.

Resumable (rerun the same command after an interruption) and parallel (``workers=2``);
``train.progress=false`` turns the progress bars off (for logs), as it does for training.
See :mod:`densephys.data.collect` for the dataset layout.

``python -m densephys.collect env=slide_collide verify=true`` collects nothing: it checks the
file sizes and every chunk's checksum of both splits (:func:`densephys.data.verify_dataset`),
names the damaged files and sequences, and exits with status 1 if any are.
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from densephys.data.splits import SPLITS, collect_splits, dataset_path


def verify_splits(cfg: DictConfig) -> int:
    from densephys.data import dataset_meta, verify_dataset

    bad = 0
    for split in SPLITS:
        path = dataset_path(cfg, split)
        if not path.exists():
            print(f"{split}: no dataset at {path}")
            bad += 1
            continue
        problems = verify_dataset(path, dataset_meta(path))
        damaged = [p for p in problems if "have no checksum" not in p]
        bad += bool(damaged)
        print(f"{split}: {path}: " + ("whole" if not problems else "; ".join(problems)))
    return 1 if bad else 0


@hydra.main(version_base="1.3", config_path="pkg://densephys.conf", config_name="config")
def main(cfg: DictConfig) -> None:
    if cfg.get("verify"):
        sys.exit(verify_splits(cfg))
    paths = collect_splits(cfg, progress=bool(cfg.train.progress))
    for split, path in paths.items():
        print(f"{split}: {path}")


def cli() -> None:
    """``python -m densephys.collect`` / ``densephys-collect``: a bad override ends it with one line
    naming it (:func:`densephys.overrides.refuse_bad_overrides`), before hydra starts."""
    from densephys.overrides import refuse_bad_overrides

    if (code := refuse_bad_overrides(sys.argv[1:])) is not None:
        sys.exit(code)
    main()


if __name__ == "__main__":
    cli()
