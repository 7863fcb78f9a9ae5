"""Experiment logging: wandb (offline by default) behind a small interface, plus flow images.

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

__all__ = ["RunLogger", "make_logger", "flow_to_rgb", "flow_strip", "new_run_id", "LOGGER_MODES"]

LOGGER_MODES = ("offline", "online", "disabled")
_SET_BY_US: set[str] = set()


def new_run_id() -> str:
    """A fresh 8-character run id (lowercase letters and digits, as wandb's)."""
    import secrets
    import string

    alphabet = string.ascii_lowercase + string.digits
    return "".join(secrets.choice(alphabet) for _ in range(8))


def flow_to_rgb(flow: np.ndarray, max_magnitude: float | None = None) -> np.ndarray:
    """Colour-code a flow field: hue = direction, brightness = magnitude (Middlebury-like).

    Args:
        flow: ``[2, H, W]`` (channel 0 along x / columns, channel 1 along y / rows), pixels.
        max_magnitude: magnitude shown at full brightness (default: the field's maximum).

    Returns:
        ``[H, W, 3]`` float RGB in ``[0, 1]``; zero flow is black.
    """
    from matplotlib.colors import hsv_to_rgb

    flow = np.asarray(flow, dtype=np.float64)
    u, v = flow[0], flow[1]
    mag = np.hypot(u, v)
    top = float(mag.max()) if max_magnitude is None else float(max_magnitude)
    top = max(top, 1e-6)
    hue = (np.arctan2(v, u) / (2 * np.pi)) % 1.0
    hsv = np.stack([hue, np.ones_like(hue), np.clip(mag / top, 0.0, 1.0)], axis=-1)
    return hsv_to_rgb(hsv)


def flow_strip(gt: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """One image of a sequence's flows: ground truth on top, prediction below, one column per step.

    Args:
        gt, pred: ``[T, 2, H, W]``.

    Returns:
        ``[2 H + 1, T (W + 1) - 1, 3]`` float RGB (white separators); both rows share one
        magnitude scale per step.
    """
    t, _, h, w = gt.shape
    out = np.ones((2 * h + 1, t * (w + 1) - 1, 3))
    for i in range(t):
        top = max(float(np.hypot(*gt[i]).max()), float(np.hypot(*pred[i]).max()), 1e-6)
        x = i * (w + 1)
        out[:h, x : x + w] = flow_to_rgb(gt[i], top)
        out[h + 1 :, x : x + w] = flow_to_rgb(pred[i], top)
    return out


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
