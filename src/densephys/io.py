"""Files and console lines shared by the whole package: atomic writes, JSON, prefixed log lines.

- :func:`atomic_write`: write a file through a temporary one in the same folder and
  ``os.replace`` (a stop at any moment leaves the old file or the new one, never a torn one),
  optionally keeping the replaced file (the previous checkpoint);
- :func:`write_json` / :func:`read_json`: JSON files, numpy and torch values written as numbers
  and lists (:func:`json_default`);
- :func:`console`: a ``print`` of ``[<app>] <message>`` lines, flushed (``[densephys.train] ...``).
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["atomic_write", "write_json", "read_json", "json_default", "console"]


def atomic_write(path: str | Path, write: Callable[[Path], Any], keep: str | Path | None = None) -> None:
    """Call ``write(tmp)`` on a temporary path beside ``path``, then move it to ``path`` at once.

    Args:
        path: the file to write.
        write: writes the whole file at the path it is given (e.g. ``lambda p: torch.save(obj, p)``).
        keep: where the file it replaces is moved first, if there is one (else it is overwritten).
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        write(tmp)
        if keep is not None and path.exists():
            # a second name for the old file first, then the new one over it: a stop at any moment
            # leaves a file at ``path`` (the old or the new one)
            keep = Path(keep)
            keep.unlink(missing_ok=True)
            try:
                os.link(path, keep)
            except OSError:  # a file system without hard links
                shutil.copy2(path, keep)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)  # a write that failed leaves no temporary file


def json_default(o: Any) -> Any:
    """``json.dumps``'s ``default``: numpy scalars as numbers, arrays and tensors as lists, paths as strings."""
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, tuple):
        return list(o)
    if isinstance(o, Path):
        return str(o)
    import torch

    if isinstance(o, torch.Tensor):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_json(path: str | Path, obj: Any, indent: int = 2) -> None:
    """Write ``obj`` as JSON to ``path`` atomically (:func:`atomic_write`, :func:`json_default`)."""
    text = json.dumps(obj, indent=indent, default=json_default)
    atomic_write(path, lambda tmp: tmp.write_text(text))


def read_json(path: str | Path) -> Any:
    return json.loads(Path(path).read_text())


def console(app: str) -> Callable[[str], None]:
    """A function printing ``[<app>] <message>`` lines (flushed): an app's progress on the console."""

    def log(msg: str) -> None:
        print(f"[{app}] {msg}", flush=True)

    return log
