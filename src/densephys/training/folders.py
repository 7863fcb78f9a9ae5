"""Run folders, checkpoints and config comparison: the library behind every app.

A *run* is one training of one model on one env at one scale, in its own folder
``<run_dir>/<run_name>/`` (default ``runs/<env>-<scale>/<model>-e<epochs>-s<seed>/``): its
``checkpoint.pt``, ``metrics.json``, ``history.json``, report and logs. The training pipeline
(:mod:`densephys.training.pipeline`) writes runs; the evaluation suite, the benchmarks and the oracle read
them through this module, so that no app imports another.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import IO, Any

import torch
from omegaconf import DictConfig

from densephys.config import ConfigError, ProbeConfig, TrainConfig, non_semantic_fields
from densephys.io import atomic_write

__all__ = [
    "CHECKPOINT", "METRICS", "HISTORY", "LOCK", "ConfigError", "RunInUseError", "NON_SEMANTIC_KEYS",
    "config_differences", "format_differences", "schema_defaults", "run_folder", "save_checkpoint", "load_checkpoint",
    "CheckpointError", "previous_checkpoint", "load_trained_model", "acquire_run_lock", "release_run_lock",
]

CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.json"
HISTORY = "history.json"

LOCK = ".run.lock"


class RunInUseError(RuntimeError):
    """Another process is training in the same run folder."""


def acquire_run_lock(folder: Path, holder: str | None = None) -> IO:
    """Lock the run folder for this process: an advisory ``flock`` on ``<folder>/.run.lock``, held
    while the returned file is open and released when the process ends, however it ends. The
    file holds ``holder`` (default: this process's pid), which the refusal quotes. A folder locked
    by another process raises :class:`RunInUseError` at once. Under torchrun rank 0 holds it for
    every rank (:func:`densephys.training.distributed.on_main`)."""
    import fcntl

    lock = open(Path(folder) / LOCK, "a+")  # noqa: SIM115 - kept open: the lock lives with the file
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        lock.seek(0)
        who = lock.read().strip() or "?"
        lock.close()
        raise RunInUseError(f"run folder {folder} is in use by another process (pid {who}); wait for it "
                            "to finish, or use another run_name") from None
    lock.seek(0)
    lock.truncate()
    lock.write(holder or str(os.getpid()))
    lock.flush()
    return lock


def release_run_lock(lock: IO) -> None:
    """Release a lock of :func:`acquire_run_lock` and close its file."""
    import fcntl

    try:
        fcntl.flock(lock, fcntl.LOCK_UN)
    finally:
        lock.close()


# Keys of a run's resolved config that do not change what it computes: where it runs and how
# it reports (threads, device, bars, logging, folder names, the per-epoch probe). Every other key is compared when a
# run is resumed (:func:`densephys.training.run`) or reused (:mod:`densephys.evaluate`).
NON_SEMANTIC_KEYS = ("run_name", "run_dir", "data_dir", "workers", "verify", "logger", "hydra",
                     *(f"train.{name}" for name in non_semantic_fields(TrainConfig)),
                     *(f"probe.{name}" for name in non_semantic_fields(ProbeConfig)))


def _flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(d, dict):
        return {prefix.rstrip("."): d}
    out: dict[str, Any] = {}
    for k, v in d.items():
        out.update(_flatten(v, f"{prefix}{k}.") if isinstance(v, dict) and v else {f"{prefix}{k}": v})
    return out


def config_differences(stored: dict, requested: dict, ignore: tuple[str, ...] = ()) -> list[tuple[str, Any, Any]]:
    """``(key, stored value, requested value)`` for every semantic key where two resolved configs differ.

    Keys under :data:`NON_SEMANTIC_KEYS` and ``ignore`` (dotted prefixes) are skipped. A key only
    ``requested`` has was added to the configs after the stored run was trained, which then ran
    with the key's old behaviour, its dataclass default (:func:`schema_defaults`): it differs
    where the requested value is not that default (shown as the stored value). A key only
    ``stored`` has (removed since) is skipped, and so is an added key without a known default.
    """
    skip = NON_SEMANTIC_KEYS + tuple(ignore)
    a, b = _flatten(stored), _flatten(requested)
    defaults = schema_defaults(requested)
    out = []
    for key in sorted(set(b) & (set(a) | set(defaults))):
        if any(key == s or key.startswith(s + ".") for s in skip):
            continue
        old = a[key] if key in a else defaults[key]
        if _comparable(old) != _comparable(b[key]):
            out.append((key, old, b[key]))
    return out


def _comparable(value: Any) -> Any:
    """Tuples as lists (a dataclass default beside a resolved config's list)."""
    if isinstance(value, (list, tuple)):
        return [_comparable(v) for v in value]
    return value


def schema_defaults(config: dict) -> dict[str, Any]:
    """The dataclass default of every field of a resolved run config's ``train``, ``probe``,
    ``env.task`` and ``model`` nodes (the model of ``model.name``), flattened to dotted keys: the
    value a run trained before the field existed ran with. Required fields (no default) and a
    model name that is not registered are left out."""
    import dataclasses

    from densephys.envs.config import TaskConfig
    from densephys.models import MODELS

    nodes: dict[str, type] = {"train": TrainConfig, "probe": ProbeConfig, "env.task": TaskConfig}
    name = (config.get("model") or {}).get("name") if isinstance(config.get("model"), dict) else None
    if name in MODELS:
        nodes["model"] = MODELS[name].config_cls
    out: dict[str, Any] = {}
    for prefix, cls in nodes.items():
        for f in dataclasses.fields(cls):
            if f.default is not dataclasses.MISSING:
                value = f.default
            elif f.default_factory is not dataclasses.MISSING:
                value = f.default_factory()
            else:
                continue
            out.update(_flatten(dataclasses.asdict(value) if dataclasses.is_dataclass(value) else value,
                                f"{prefix}.{f.name}."))
    return out


def format_differences(diffs: list[tuple[str, Any, Any]], limit: int = 6) -> str:
    shown = ", ".join(f"{k}: {a!r} there, {b!r} asked" for k, a, b in diffs[:limit])
    return shown + (f" (and {len(diffs) - limit} more)" if len(diffs) > limit else "")


def run_folder(cfg: DictConfig) -> Path:
    """``<run_dir>/<run_name>`` (default ``runs/<env>-<scale>/<model>-e<epochs>-s<seed>``)."""
    return Path(cfg.run_dir) / str(cfg.run_name)


class CheckpointError(RuntimeError):
    """A checkpoint file cannot be read (truncated or damaged); the message says what to do."""


def previous_checkpoint(path: Path) -> Path:
    """Where :func:`save_checkpoint` keeps the checkpoint before the latest (``checkpoint.prev.pt``)."""
    path = Path(path)
    return path.with_name(f"{path.stem}.prev{path.suffix}")


def save_checkpoint(path: Path, payload: dict) -> None:
    """Write ``payload`` to ``path`` atomically (a temporary file, then ``os.replace``), keeping the
    checkpoint it replaces as :func:`previous_checkpoint`: a latest one damaged on disk then costs
    at most one checkpoint interval of work."""
    path = Path(path)
    atomic_write(path, lambda tmp: torch.save(payload, tmp), keep=previous_checkpoint(path))


def load_checkpoint(path: Path) -> dict:
    """Read a checkpoint on the CPU; a damaged file raises :class:`CheckpointError` naming it and
    the way out (the previous checkpoint where one is kept)."""
    path = Path(path)
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except FileNotFoundError:
        raise
    except Exception as e:  # noqa: BLE001 - torch raises OSError, RuntimeError, EOFError, UnpicklingError ...
        prev = previous_checkpoint(path)
        way_out = (f"the checkpoint before it is intact at {prev}: move it to {path} to resume from there "
                   f"(one checkpoint interval earlier)" if prev.exists() and prev != path else
                   "delete it (and the run folder's other files) to train the run from the start")
        raise CheckpointError(f"cannot read checkpoint {path} ({type(e).__name__}: {e}); the file is damaged or "
                              f"truncated. {way_out[0].upper() + way_out[1:]}.") from None


def load_trained_model(folder: str | Path, device: str | torch.device = "cpu") -> torch.nn.Module:
    """The model of a run folder's checkpoint, in eval mode on ``device``."""
    from densephys.models import build_model

    path = Path(folder) / CHECKPOINT
    if not path.exists():
        raise FileNotFoundError(f"no {CHECKPOINT} in {folder}; train the run first (python -m densephys.train ...)")
    ck = load_checkpoint(path)
    model, _ = build_model(ck.get("model_name", "densephysnet"), ck["model_config"])
    model.load_state_dict(ck["model"])
    return model.to(device).eval()
