"""Simulated sequences written as a folder of depth frames, the way a real robot's would come.

:func:`export_folder` writes sequences of a collected dataset (:mod:`densephys.data.collect`) in
the layout :mod:`densephys.data.importer` reads (told there), optionally through a depth camera's
noise (:mod:`densephys.data.depth_noise`): the frames (``.npy`` metres, lossless, or 16-bit PNG
millimetres), the actions, the objects' first-frame positions (so the import numbers the objects
as the simulator did), the true properties as labels, the camera, and ``source.json`` (which
dataset, which sequences, which noise; and the source's identity, which an import of every
sequence keeps, so that the main job takes the imported dataset for the simulated one).

Simulated data on estimated flow is this export, then the import: the imported dataset holds the
estimated flow in ``("next", "flow")`` (and so as the observed-flow input), nothing else changes.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import asdict
from pathlib import Path

import cv2
import numpy as np

from densephys import actions as A
from densephys import keys
from densephys.data.depth_noise import DepthNoise
from densephys.data.reader import dataset_meta, load_dataset
from densephys.io import write_json

__all__ = ["FORMATS", "export_folder", "frame_name", "read_source", "write_frame"]

FORMATS = ("npy", "png")
IDENTITY_KEYS = ("task", "steps_per_sequence", "num_sequences", "seed", "chunk_size")


def frame_name(t: int, fmt: str) -> str:
    """File name of frame ``t`` (the depth before interaction ``t``; frame ``T`` after the last)."""
    return f"depth_{t:03d}.{fmt}"


def write_frame(path: Path, depth: np.ndarray, fmt: str) -> None:
    """One ``[H, W]`` depth frame (metres, 0 = no reading): ``npy`` float32 metres or ``png`` uint16 mm."""
    if fmt == "npy":
        np.save(path, np.asarray(depth, dtype=np.float32))
    elif fmt == "png":
        mm = np.round(np.asarray(depth, dtype=np.float64) * 1000.0)
        if not cv2.imwrite(str(path), np.clip(mm, 0, 65535).astype(np.uint16)):
            raise OSError(f"could not write {path}")
    else:
        raise ValueError(f"frame format must be one of {', '.join(FORMATS)}, got {fmt!r}")


def _frames(td, n: int) -> np.ndarray:
    """``[T + 1, H, W]`` float32 depth of sequence ``n``: before each interaction, then after the last."""
    d = td.get(keys.DEPTH)[n, :, 0].float().numpy()
    last = td.get(keys.NEXT_DEPTH)[n, -1:, 0].float().numpy()
    return np.concatenate([d, last], 0)


def _actions(td, n: int) -> list[dict]:
    fields = {f: td.get((keys.ACTION, f))[n].tolist() for f in A.FIELD_NAMES}
    return [{"type": A.INTERACTIONS[fields["type"][t]], **{f: int(fields[f][t]) for f in A.FIELD_NAMES if f != "type"}}
            for t in range(len(fields["type"]))]


def _objects_and_labels(td, n: int) -> tuple[dict, dict]:
    """First-frame pixel positions (column, row) of the present slots, and their true properties."""
    seg = td.get(keys.SEGMENTATION)[n, 0].numpy()
    phys = td.get(keys.PHYSICS)[n, 0]
    present = phys.get(keys.PRESENT).numpy()
    rows, cols = np.indices(seg.shape)
    k = int(np.flatnonzero(present).max()) + 1 if present.any() else 0
    positions = [[float(cols[seg == s + 1].mean()), float(rows[seg == s + 1].mean())] if (seg == s + 1).any() else None
                 for s in range(k)]
    labels = {name: phys.get(key)[:k].tolist() for name, key in
              (("mass", keys.MASS), ("friction", keys.FRICTION), ("mass_bin", keys.MASS_BIN),
               ("friction_bin", keys.FRICTION_BIN), ("material", keys.MATERIAL), ("shape_id", keys.SHAPE_ID))}
    return {"positions": positions}, labels


def _export_sequence(folder: Path, td, n: int, index: int, noise: DepthNoise, seed: int, fmt: str) -> None:
    folder.mkdir()
    for t, frame in enumerate(_frames(td, n)):
        rng = np.random.default_rng([int(seed), int(index), t])
        write_frame(folder / frame_name(t, fmt), noise.apply(frame, rng), fmt)
    objects, labels = _objects_and_labels(td, n)
    write_json(folder / "actions.json", _actions(td, n))
    write_json(folder / "objects.json", objects)
    write_json(folder / "labels.json", labels)


def export_folder(dataset: str | Path, out: str | Path, sequences: int | None = None, start: int = 0,
                  noise: DepthNoise | None = None, seed: int = 0, fmt: str = "npy") -> Path:
    """Write finished sequences ``start .. start + sequences`` of a collected dataset (its sizes
    checked; a dataset still being collected gives its finished ones) as a folder of frames.

    Args:
        dataset: a collected dataset.
        out: the folder to write (must not exist or be empty); written beside it, then moved into
            place, so an interrupted export leaves nothing at ``out``.
        sequences: how many (default: all from ``start``).
        noise: depth noise (:class:`DepthNoise`; None: none). Frame ``t`` of sequence ``i`` draws
            from ``numpy.random.default_rng([seed, i, t])``.
        fmt: ``npy`` (float32 metres) or ``png`` (uint16 millimetres).

    Returns:
        ``out`` as a :class:`~pathlib.Path`.
    """
    from densephys.data.reader import finished

    if fmt not in FORMATS:
        raise ValueError(f"fmt must be one of {', '.join(FORMATS)}, got {fmt!r}")
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise FileExistsError(f"{out} exists and is not an empty folder; choose a new one")
    meta = dataset_meta(dataset)
    td = load_dataset(dataset, complete=False)
    index = finished(dataset)
    stop = len(index) if sequences is None else min(len(index), start + int(sequences))
    if not 0 <= start < stop:
        raise ValueError(f"no sequences to export from {dataset}: start={start}, stop={stop}, it has {len(index)} finished")
    source = {"dataset": str(dataset), "indices": index[start:stop].tolist(), "format": fmt,
              "noise": asdict(noise or DepthNoise.none()), "noise_seed": seed,
              "identity": {k: meta.get(k) for k in IDENTITY_KEYS}}
    tmp = out.parent / f".{out.name}.export-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        for n in range(start, stop):
            _export_sequence(tmp / f"seq_{int(index[n]):06d}", td, n, int(index[n]), noise or DepthNoise.none(), seed, fmt)
        write_json(tmp / "camera.json", meta["camera"])
        write_json(tmp / "source.json", source)
        if out.exists():
            out.rmdir()
        os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def read_source(folder: str | Path) -> dict | None:
    """The ``source.json`` of an exported folder (None for a folder that was not exported)."""
    f = Path(folder) / "source.json"
    return json.loads(f.read_text()) if f.exists() else None

