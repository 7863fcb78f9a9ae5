"""Dataset locations and collection of the train / test splits of a composed config."""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from densephys.data.collect import collect
from densephys.envs.config import TaskConfig

SPLITS = ("train", "test")


def task_config(cfg: DictConfig, split: str) -> TaskConfig:
    """The env's :class:`TaskConfig` for a split: train shapes for ``train``, novel shapes for ``test``."""
    task = OmegaConf.to_container(cfg.env.task, resolve=True)
    task["shape_split"] = split
    return TaskConfig.from_dict(task)


def steps_per_sequence(cfg: DictConfig) -> int:
    steps = cfg.scale.get("steps_per_sequence")
    return int(cfg.env.steps_per_sequence if steps is None else steps)


def dataset_path(cfg: DictConfig, split: str) -> Path:
    """``<data_dir>/<env>-<scale>/<split>``."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    return Path(cfg.data_dir) / f"{cfg.env.name}-{cfg.scale.name}" / split


def collect_splits(cfg: DictConfig, progress: bool = True) -> dict[str, Path]:
    """Collect (or finish) the train and test datasets of ``cfg``; returns their paths."""
    for field in ("train_sequences", "test_sequences"):
        val = cfg.scale.get(field)
        if not isinstance(val, int) or val <= 0:
            raise ValueError(f"scale.{field} must be a positive integer, got {val!r}")
    steps = steps_per_sequence(cfg)
    if steps <= 0:
        raise ValueError(f"steps_per_sequence (env or scale) must be a positive integer, got {steps}")
    out = {}
    for split in SPLITS:
        n = int(cfg.scale[f"{split}_sequences"])
        out[split] = collect(
            dataset_path(cfg, split), task_config(cfg, split), steps=steps, num_sequences=n,
            seed=int(cfg.seed) + SPLITS.index(split), workers=int(cfg.workers), progress=progress,
        )
    return out
