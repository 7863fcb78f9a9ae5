"""Read a collected dataset (:mod:`densephys.data.collect` writes it; the layout is told there).

- :func:`load_dataset`: the ``[num_sequences, steps]`` TensorDict, memory-mapped, its file sizes checked;
- :func:`dataset_meta`: its ``densephys_dataset.json``;
- :func:`finished`: the indices of its finished sequences (one marker file each in ``done/``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

from densephys.data.integrity import check_sizes, verify_dataset

__all__ = ["META_FILE", "DONE_DIR", "load_dataset", "dataset_meta", "finished"]

META_FILE = "densephys_dataset.json"
DONE_DIR = "done"


def finished(path: str | Path) -> np.ndarray:
    """Indices of the finished sequences of the dataset at ``path``."""
    d = Path(path) / DONE_DIR
    if not d.exists():
        return np.zeros(0, dtype=np.int64)
    return np.array(sorted(int(p.name) for p in d.iterdir() if p.name.isdigit()), dtype=np.int64)


def load_dataset(path: str | Path, complete: bool = True, verify: bool = False) -> TensorDict:
    """Load a dataset as a ``[num_sequences, steps]`` TensorDict (memory-mapped read-only,
    copy-on-write; float16 kept).

    The memmap files must have the sizes the collector recorded (else
    :class:`~densephys.data.integrity.DatasetDamagedError`, naming them, before anything is
    mapped); ``verify`` also recomputes every chunk's checksum.

    Args:
        path: dataset folder.
        complete: raise if some sequences are not finished (else return only finished ones).
        verify: check the checksums too (reads every byte once: ~1 s per GB).
    """
    path = Path(path)
    if not (path / META_FILE).exists():
        raise FileNotFoundError(f"no densephys dataset at {path} (missing {META_FILE})")
    meta = dataset_meta(path)
    check_sizes(path, meta)
    if verify:
        problems = [p for p in verify_dataset(path, meta) if "have no checksum" not in p]
        if problems:
            from densephys.data.integrity import DatasetDamagedError

            raise DatasetDamagedError(f"dataset {path} is damaged: {'; '.join(problems)}; collect it again")
    td = TensorDict.load_memmap(path, mode="r")
    idx = finished(path)
    if len(idx) < td.shape[0]:
        if complete:
            raise ValueError(f"dataset {path} is incomplete: {len(idx)} of {td.shape[0]} sequences; rerun the collection")
        td = td[torch.as_tensor(idx)]
    return td


def dataset_meta(path: str | Path) -> dict:
    """The metadata (``densephys_dataset.json``) of the dataset at ``path``."""
    return json.loads((Path(path) / META_FILE).read_text())
