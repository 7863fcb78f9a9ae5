"""Datasets that prove they are whole: expected file sizes and per-chunk checksums.

At allocation the collector records the size of every memmap file of a dataset in its
metadata (``files``); after each chunk of sequences is finished it writes the SHA-256 of that
chunk's bytes in every file to ``checksums/<first>-<last>.json``. Loading checks the sizes (a
truncated file is refused before it is mapped: mapping would grow it back with zeros), and
:func:`verify_dataset` (``python -m densephys.collect verify=true``) recomputes every checksum
and names the damaged files and sequences.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from densephys.io import write_json

CHECKSUM_DIR = "checksums"

__all__ = ["DatasetDamagedError", "CHECKSUM_DIR", "memmap_files", "file_sizes", "check_sizes",
           "write_chunk_checksums", "verify_dataset"]


class DatasetDamagedError(ValueError):
    """A dataset's files do not match what the collector recorded (the message names them)."""


def memmap_files(path: Path) -> list[str]:
    """Relative paths of the memmap data files of the dataset at ``path``, sorted."""
    return sorted(str(p.relative_to(path)) for p in Path(path).rglob("*.memmap"))


def file_sizes(path: Path) -> dict[str, int]:
    return {rel: os.path.getsize(Path(path) / rel) for rel in memmap_files(path)}


def check_sizes(path: Path, meta: dict) -> None:
    """Raise :class:`DatasetDamagedError` if a recorded memmap file is missing or of another size."""
    expected = meta.get("files")
    if expected is None:  # a dataset collected before sizes were recorded
        return
    bad = []
    for rel, size in expected.items():
        f = Path(path) / rel
        if not f.exists():
            bad.append(f"{rel}: missing")
        elif f.stat().st_size != size:
            bad.append(f"{rel}: {f.stat().st_size} bytes, expected {size}")
    if bad:
        raise DatasetDamagedError(f"dataset {path} is damaged ({'; '.join(bad)}); collect it again "
                                  "(delete the folder and rerun the collection)")


def _chunk_digests(path: Path, num_sequences: int, first: int, last: int, files: list[str]) -> dict[str, str]:
    out = {}
    for rel in files:
        f = Path(path) / rel
        size = f.stat().st_size
        row = size // num_sequences
        h = hashlib.sha256()
        with open(f, "rb") as fh:
            fh.seek(first * row)
            remaining = (last + 1 - first) * row
            while remaining > 0:
                block = fh.read(min(remaining, 1 << 22))
                if not block:
                    break
                h.update(block)
                remaining -= len(block)
        out[rel] = h.hexdigest()
    return out


def _checksum_file(path: Path, first: int, last: int) -> Path:
    return Path(path) / CHECKSUM_DIR / f"{first:07d}-{last:07d}.json"


def write_chunk_checksums(path: Path, num_sequences: int, chunk: list[int]) -> None:
    """Record the SHA-256 of sequences ``chunk`` (consecutive) in every memmap file."""
    first, last = int(min(chunk)), int(max(chunk))
    target = _checksum_file(path, first, last)
    target.parent.mkdir(exist_ok=True)
    digests = _chunk_digests(path, num_sequences, first, last, memmap_files(path))
    write_json(target, {"first": first, "last": last, "sha256": digests}, indent=1)


def verify_dataset(path: Path, meta: dict) -> list[str]:
    """Every problem found in the dataset at ``path`` (empty: whole): file sizes, then the
    checksum of every chunk (files and sequence ranges named), and chunks never checksummed."""
    path = Path(path)
    problems = []
    try:
        check_sizes(path, meta)
    except DatasetDamagedError as e:
        return [str(e)]
    n = int(meta["num_sequences"])
    covered = set()
    for cf in sorted((path / CHECKSUM_DIR).glob("*.json")) if (path / CHECKSUM_DIR).exists() else []:
        rec = json.loads(cf.read_text())
        first, last = int(rec["first"]), int(rec["last"])
        covered.update(range(first, last + 1))
        now = _chunk_digests(path, n, first, last, list(rec["sha256"]))
        for rel, digest in rec["sha256"].items():
            if now[rel] != digest:
                problems.append(f"{rel}: sequences {first}-{last} differ from their checksum")
    missing = n - len(covered)
    if missing:
        problems.append(f"{missing} of {n} sequences have no checksum (collected before checksums were "
                        "recorded, or not finished)")
    return problems
