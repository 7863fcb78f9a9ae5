"""Collect the train and test datasets of a config: ``python -m densephys.collect env=slide_collide``.

Resumable (rerun the same command after an interruption) and parallel (``workers=2``);
``train.progress=false`` turns the progress bars off (for logs), as it does for training.
See :mod:`densephys.data.collect` for the dataset layout.

``python -m densephys.collect env=slide_collide verify=true`` collects nothing: it checks the
file sizes and every chunk's checksum of both splits (:func:`densephys.data.verify_dataset`),
names the damaged files and sequences, and exits with status 1 if any are.

``python -m densephys.collect source=folder path=<folder> out=<dataset> [flow=rigid|dis|farneback]
[max_objects=N] [min_height=0.005] [min_area=3]`` imports a folder of depth frames and actions (a
real robot's, or simulated ones exported by ``python -m densephys.sim2real``) as a dataset with
estimated flow (:mod:`densephys.data.importer`; docs/real-data.md); bad input ends it with one line
naming the file and the field (exit status 2), nothing written.
"""

from __future__ import annotations

import dataclasses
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


@dataclasses.dataclass
class ImportOptions:
    """``source=folder``: the importer's options (:func:`densephys.data.importer.import_folder`)."""

    source: str = dataclasses.field(default="folder", metadata={"choices": ("folder",)})
    path: str = "???"
    out: str = "???"
    flow: str = dataclasses.field(default="rigid", metadata={"choices": ("rigid", "dis", "farneback")})
    max_objects: int | None = None
    min_height: float = 0.005
    min_area: int = 3
    progress: bool = True


def import_main(args: list[str]) -> int:
    """``source=folder ...``: import a folder of frames (exit status 0, or 2 with one line on bad input)."""
    from densephys.data.importer import FolderError, import_folder
    from densephys.overrides import OptionError, parse_options

    try:
        opts = parse_options(ImportOptions, args)
        out = import_folder(opts.path, opts.out, flow=opts.flow, max_objects=opts.max_objects,
                            min_height=opts.min_height, min_area=opts.min_area, progress=opts.progress)
    except (OptionError, FolderError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"imported {opts.path} -> {out}")
    return 0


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

    if any(a.startswith("source=") for a in sys.argv[1:]):
        sys.exit(import_main(sys.argv[1:]))
    if (code := refuse_bad_overrides(sys.argv[1:])) is not None:
        sys.exit(code)
    main()


if __name__ == "__main__":
    cli()
