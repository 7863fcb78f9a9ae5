"""The evaluation suite's experiments, by name (``python -m densephys.evaluate experiment=<name>``).

An experiment is a config ``conf/experiment/<name>.yaml`` (its runs, the paper's numbers, the keys
where it differs from :class:`densephys.config.ExperimentConfig`, whose schema
``densephys_schema/experiment`` it lists first in its defaults; an experiment with keys of its own
lists its subclass's, ``densephys_schema/experiment_<name>``, :data:`densephys.config.EXPERIMENT_CONFIGS`)
plus one module here that registers an ``analyse`` function::

    from densephys.experiments import Analysis, register_experiment

    def analyse(exp, results, out_dir, seeds) -> Analysis:
        ...  # tables from the finished runs (densephys.experiments.RunResult)

    register_experiment("mine", analyse)

The runner (:func:`densephys.experiments.runner.run_experiment`) trains or reuses the runs and
writes ``<experiment>.md`` / ``.json`` and the figures from the :class:`Analysis`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

from densephys.io import console

if TYPE_CHECKING:
    from omegaconf import DictConfig

__all__ = ["Analysis", "ExperimentError", "RunResult", "log", "register_experiment", "get_experiment",
           "available_experiments"]

log = console("densephys.evaluate")
"""The runner's and the experiments' console lines: ``[densephys.evaluate] <message>``."""


class ExperimentError(ValueError):
    """A bad experiment config or command line (the message names the field and value)."""


@dataclass
class RunResult:
    """One finished (run, seed) of an experiment, as the runner hands it to the analysis: its metrics
    (``metrics.json``, or its run record's), composed config and run folder."""

    env: str
    model: str
    seed: int
    folder: Path
    metrics: dict
    cfg: DictConfig
    seconds: float
    reused: bool
    record: Path | None = None  # the run record the metrics came from (its folder is gone), else None


@dataclass
class Analysis:
    """What an experiment's module makes of its runs.

    Attributes:
        tables: the numbers (``tables.rows`` etc.), saved in ``<experiment>.json``.
        targets: one line per target checked, for the markdown and the console.
        lines: the markdown table(s).
        notes: markdown paragraphs printed under the tables.
        figures: name -> PNG path, shown in the markdown and logged to wandb.
    """

    tables: dict[str, Any]
    targets: list[str]
    lines: list[str]
    notes: list[str] = field(default_factory=list)
    figures: dict[str, Path] = field(default_factory=dict)


_REGISTRY: dict[str, Callable[..., Analysis]] = {}
# modules of this package that are not experiments
_NOT_EXPERIMENTS = ("runner", "records", "tables", "measures")


def register_experiment(name: str, analyse: Callable[..., Analysis]) -> None:
    """Register ``analyse(exp, results, out_dir, seeds) -> Analysis`` under ``name``."""
    if name in _REGISTRY and _REGISTRY[name] is not analyse:
        raise ValueError(f"experiment {name!r} is already registered")
    _REGISTRY[name] = analyse


def _load_builtin() -> None:
    """Import every module of this package (each registers its experiment): a new experiment is
    one module here plus its ``conf/experiment/<name>.yaml``."""
    import pkgutil

    for mod in pkgutil.iter_modules(__path__):
        if mod.name not in _NOT_EXPERIMENTS and not mod.name.startswith("_"):
            importlib.import_module(f"densephys.experiments.{mod.name}")


def available_experiments() -> list[str]:
    _load_builtin()
    return sorted(_REGISTRY)


def get_experiment(name: str) -> Callable[..., Analysis]:
    _load_builtin()
    if name not in _REGISTRY:
        raise ExperimentError(f"experiment.name {name!r}: expected one of {sorted(_REGISTRY)}")
    return _REGISTRY[name]
