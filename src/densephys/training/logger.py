"""Experiment logging: wandb (offline by default) behind a small interface (flow images are
:mod:`densephys.training.pictures`).

:func:`make_logger` returns a :class:`RunLogger`:

- ``logger.mode=offline`` (default): ``wandb.init(mode="offline")`` writing
  ``<run folder>/wandb/offline-run-<time>-<id>/`` with no network use (~1-2 s). The mode is
  always passed explicitly (torchrl's ``WandbLogger(offline=True)`` sets an undocumented mode).
- ``logger.mode=online``: the same, uploading as it goes (needs network and a login).
- ``logger.mode=disabled``: a no-op logger that does not even import wandb (tests).

Resuming. Offline wandb ignores ``resume``: a rerun of a stopped job cannot append to the
offline folder written before. The main job therefore keeps its own run id and step counter in
its checkpoint and, on resume, starts a *new* offline run with the *same* id, logging at the
step numbers where the previous one stopped; each invocation leaves one
``offline-run-*-<id>`` folder. ``wandb sync <run folder>/wandb/offline-run-*`` uploads them in
order under that one run id (not verified here: these machines have no network). The
numbers never depend on wandb: ``metrics.json``, ``history.json`` and ``report.md`` in the run
folder hold everything that is logged.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["RunLogger", "make_logger", "new_run_id", "LOGGER_MODES"]

LOGGER_MODES = ("offline", "online", "disabled")
_SET_BY_US: set[str] = set()


def new_run_id() -> str:
    """A fresh 8-character run id (lowercase letters and digits, as wandb's)."""
    import secrets
    import string

    alphabet = string.ascii_lowercase + string.digits
    return "".join(secrets.choice(alphabet) for _ in range(8))


class RunLogger:
    """Logs scalars, images, tables and files of one run; a no-op when ``mode == "disabled"``."""

    def __init__(self, mode: str, run=None):
        self.mode = mode
        self._run = run

    @property
    def enabled(self) -> bool:
        return self._run is not None

    @property
    def run_dir(self) -> str | None:
        """The wandb run's local folder (None when disabled)."""
        return None if self._run is None else self._run.dir

    def log(self, metrics: dict[str, Any], step: int) -> None:
        if self._run is not None:
            self._run.log(dict(metrics), step=int(step))

    def log_images(self, images: dict[str, np.ndarray | str | Path], step: int,
                   captions: dict[str, str] | None = None) -> None:
        """Images as ``[H, W, 3]`` float arrays in [0, 1] or paths of PNG files."""
        if self._run is None:
            return
        import wandb

        captions = captions or {}
        out = {}
        for name, img in images.items():
            if isinstance(img, (str, Path)):
                data = str(img)
            else:
                data = np.asarray(img)
                if data.dtype != np.uint8:
                    data = (np.clip(data, 0.0, 1.0) * 255).round().astype(np.uint8)
            out[name] = wandb.Image(data, caption=captions.get(name))
        self._run.log(out, step=int(step))

    def log_table(self, name: str, columns: list[str], rows: list[list[Any]], step: int) -> None:
        if self._run is None:
            return
        import wandb

        self._run.log({name: wandb.Table(columns=columns, data=rows)}, step=int(step))

    def summary(self, values: dict[str, Any]) -> None:
        if self._run is not None:
            for k, v in values.items():
                self._run.summary[k] = v

    def log_artifact(self, path: str | Path, name: str, type: str = "model",
                     metadata: dict | None = None) -> None:
        """Log the file ``path`` as an artifact ``name`` (``/``, which wandb refuses in artifact
        names, becomes ``-``: run names such as ``slide_collide-cpu/densephysnet-e7-s0`` have one)."""
        if self._run is None:
            return
        import wandb

        art = wandb.Artifact(name.replace("/", "-"), type=type, metadata=metadata or {})
        art.add_file(str(path))
        self._run.log_artifact(art)

    def finish(self, exit_code: int = 0) -> None:
        if self._run is not None:
            self._run.finish(exit_code=exit_code)
            self._run = None


def make_logger(logger_cfg, run_folder: str | Path, run_id: str, config: dict, name: str) -> RunLogger:
    """Start the run's logger.

    Args:
        logger_cfg: the ``logger`` config node (``mode``, ``project``, ``entity``, ``group``,
            ``tags``).
        run_folder: the run folder; wandb writes ``<run_folder>/wandb/``.
        run_id: the run id (kept in the checkpoint; reused on resume).
        config: the resolved config (logged as the run's config).
        name: display name of the run.
    """
    mode = str(logger_cfg.mode)
    if mode not in LOGGER_MODES:
        raise ValueError(f"logger.mode must be one of {LOGGER_MODES}, got {mode!r}")
    if mode == "disabled":
        return RunLogger(mode)
    os.environ.setdefault("WANDB_SILENT", "true")
    # keep wandb's staging copies (artifacts) and caches inside the run folder, unless the
    # user chose other places (wandb's defaults are under ~/.local/share and ~/.cache)
    for var, sub in (("WANDB_DATA_DIR", "data"), ("WANDB_CACHE_DIR", "cache")):
        if var not in os.environ or var in _SET_BY_US:
            os.environ[var] = str(Path(run_folder) / "wandb" / sub)
            _SET_BY_US.add(var)
    import wandb

    Path(run_folder).mkdir(parents=True, exist_ok=True)
    tags = list(logger_cfg.get("tags") or [])
    run = wandb.init(
        mode=mode,
        project=str(logger_cfg.project),
        entity=logger_cfg.get("entity"),
        group=logger_cfg.get("group"),
        tags=tags or None,
        dir=str(run_folder),
        id=run_id,
        name=name,
        resume="allow",  # honoured online; ignored offline (see the module docs)
        config=config,
        settings=wandb.Settings(console="off", silent=True),
    )
    return RunLogger(mode, run)
