"""The config nodes of a run, validated: ``train`` (:class:`TrainConfig`), ``probe``
(:class:`ProbeConfig`) and ``model`` (the registered model's config dataclass); and the
``experiment`` node of the evaluation suite (:class:`ExperimentConfig`, with the extra settings of
some experiments in its subclasses, :data:`EXPERIMENT_CONFIGS`).

Each field's default is written once, here (``conf/scale/`` and the command line set the values of a run).
A field whose value does not change what a run computes (threads, device, progress bars, logging)
carries ``metadata={"semantic": False}``; :data:`densephys.training.folders.NON_SEMANTIC_KEYS` is derived
from that, so a resumed or reused run may change exactly those.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from densephys import keys
from densephys.models import available_models, build_config
__all__ = ["ConfigError", "DEVICES", "TrainConfig", "ProbeConfig", "ExperimentConfig", "EXPERIMENT_CONFIGS",
           "model_name_from", "model_config_from", "train_config_from", "probe_config_from", "experiment_config_from",
           "resolve_device", "non_semantic_fields", "schema_of"]

class ConfigError(ValueError):
    """A config node holds an unknown key or a bad value (the message names it)."""


DEVICES = ("auto", "cpu", "cuda")
AMP_MODES = ("off", "bf16")
LR_SCHEDULES = ("exponential", "cosine")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """The ``train`` config node (its defaults here, the sizes of each scale in ``conf/scale/``).

    Attributes:
        epochs: passes over the train split.
        batch_size: whole sequences per batch (paper: 32).
        lr: Adam learning rate (paper: 1e-3).
        lr_decay: multiplicative lr decay per epoch (paper: 0.9); ``lr_schedule=exponential`` only.
        lr_schedule: ``exponential`` (the paper: ``lr x lr_decay^epoch``) or ``cosine``
            (``lr_min + (lr - lr_min) (1 + cos(pi e / epochs)) / 2`` at epoch ``e = 0..epochs-1``:
            anneals to near ``lr_min`` within the run's ``epochs``, whatever their number; a
            resumed run with a larger ``train.epochs`` follows the longer schedule from then on).
        lr_min: the cosine schedule's floor.
        betas: Adam betas (paper: 0.9, 0.95).
        weight_decay: Adam weight decay.
        grad_clip: max global gradient norm (null: no clipping).
        num_threads: torch CPU threads (null: torch's default).
        device: ``auto`` (cuda if available), ``cpu`` or ``cuda``.
        amp: ``off`` or ``bf16``: the training step's forward under bfloat16 autocast (CUDA, or
            a CPU with native bfloat16: on the 2-core Xeon with AMX, 1.24x the frames/s of
            float32 in channels_last, 1.40x with ``model.channels_last=false``; ``python -m
            densephys.bench model``). Validation, the probe
            and inference stay in float32.
        seed: seed of the model init and the batch order.
        max_train_sequences: use only the first this many train sequences (null: all).
        val_sequences: test-split sequences validated after each epoch (null: all); the final
            validation always uses all.
        eval_batch_size: sequences per forward pass in validation and the probe.
        log_every: log the training loss every this many steps.
        flow_examples: sequences shown in the flow images.
        progress: tqdm progress bars.
        checkpoint_every: also checkpoint every this many optimizer steps within an epoch, so
            that a stopped run loses at most that many (null: only at epoch ends). A run resumed
            from such a checkpoint skips the batches of that epoch already trained (the batch order
            is that of ``(seed, epoch)``), so it equals an uninterrupted one.
        stream_data: read the per-step fields of the datasets from disk batch by batch
            (:class:`densephys.data.sequences.StreamedField`) instead of loading both splits into
            RAM as float32; the same values, so the same results.
        what_if: what-if actions per step in the loss (what-if supervision, beyond the paper;
            the dataset's are collected with ``env.task.what_if_actions``): null, every one the
            dataset holds (none for a model without a what-if loss); 0, the paper's loss on the
            executed action alone; k, the first k (refused where the dataset holds fewer).
        debug_nan_at_step: TEST HOOK: make the loss of this global step NaN (null: off). Steps
            count optimizer steps from 1, as logged (``history.json``, wandb's step axis).
    """

    epochs: int = 10
    batch_size: int = 32
    lr: float = 1e-3
    lr_decay: float = 0.9
    lr_schedule: str = "exponential"
    lr_min: float = 0.0
    betas: tuple[float, float] = (0.9, 0.95)
    weight_decay: float = 0.0
    grad_clip: float | None = None
    num_threads: int | None = dataclasses.field(default=None, metadata={"semantic": False})
    device: str = dataclasses.field(default="auto", metadata={"semantic": False})
    amp: str = "off"
    seed: int = 0
    max_train_sequences: int | None = None
    val_sequences: int | None = None
    eval_batch_size: int = dataclasses.field(default=32, metadata={"semantic": False})
    log_every: int = dataclasses.field(default=10, metadata={"semantic": False})
    flow_examples: int = dataclasses.field(default=3, metadata={"semantic": False})
    progress: bool = dataclasses.field(default=True, metadata={"semantic": False})
    checkpoint_every: int | None = dataclasses.field(default=50, metadata={"semantic": False})
    stream_data: bool = dataclasses.field(default=False, metadata={"semantic": False})
    what_if: int | None = None
    debug_nan_at_step: int | None = dataclasses.field(default=None, metadata={"semantic": False})

    def __post_init__(self) -> None:
        object.__setattr__(self, "betas", tuple(float(b) for b in self.betas))
        for name in ("epochs", "batch_size", "eval_batch_size", "log_every"):
            _positive_int("train", name, getattr(self, name), minimum=1 if name != "epochs" else 0)
        _positive_int("train", "flow_examples", self.flow_examples, minimum=0)
        if self.what_if is not None:
            _positive_int("train", "what_if", self.what_if, minimum=0)
        for name in ("num_threads", "max_train_sequences", "val_sequences", "checkpoint_every"):
            if getattr(self, name) is not None:
                _positive_int("train", name, getattr(self, name), minimum=1)
        if self.debug_nan_at_step is not None:
            _positive_int("train", "debug_nan_at_step", self.debug_nan_at_step, minimum=0)
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise ConfigError(f"train.lr must be a positive number, got {self.lr!r}")
        if not 0 < self.lr_decay <= 1:
            raise ConfigError(f"train.lr_decay must be in (0, 1], got {self.lr_decay!r}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ConfigError(f"train.lr_schedule must be one of {LR_SCHEDULES}, got {self.lr_schedule!r}")
        if not (0 <= self.lr_min < self.lr and math.isfinite(self.lr_min)):
            raise ConfigError(f"train.lr_min must be in [0, train.lr={self.lr!r}), got {self.lr_min!r}")
        if len(self.betas) != 2 or not all(0 <= b < 1 for b in self.betas):
            raise ConfigError(f"train.betas must be two numbers in [0, 1), got {list(self.betas)!r}")
        if self.grad_clip is not None and not self.grad_clip > 0:
            raise ConfigError(f"train.grad_clip must be > 0 or null, got {self.grad_clip!r}")
        if self.device not in DEVICES:
            raise ConfigError(f"train.device must be one of {DEVICES}, got {self.device!r}")
        if self.amp not in AMP_MODES:
            raise ConfigError(f"train.amp must be one of {AMP_MODES}, got {self.amp!r}")


@dataclasses.dataclass(frozen=True)
class ProbeConfig:
    """The ``probe`` config node: the property-decoding probe at the end of every run.

    Attributes:
        enabled: run the probe.
        train_split: ``train`` (decoders fit on train-split sequences, scored on the test
            split) or ``test`` (fit and scored on disjoint parts of the test split).
        train_sequences: sequences the decoders are fit on (``train_split=train``: the first
            this many of the train split; null: all).
        test_sequences: test-split sequences used (null: all).
        test_fraction: with ``train_split=test``, the fraction of the test split scored (the
            rest is fit).
        pool: bounding-box features are ``channels x pool x pool``.
        C: inverse L2 strength of the logistic regressions.
        max_iter: lbfgs iterations.
        per_step: also decode at every step 0..T-1 (one decoder per step).
        per_step_reps: the representations decoded per step (``R_p``, ``R_v``, ``R_m``).
        curve: also probe after every epoch (the learning curve of the representation; each
            epoch's entry of ``history.json`` / ``metrics.json["val_history"]`` gets a ``probe``
            record, the report a figure, wandb ``curve/*``): decoders fit on the first
            ``curve_train_sequences`` train-split sequences, scored on the per-epoch validation
            sequences (the first ``train.val_sequences`` of the test split: a fixed subset).
        curve_train_sequences: train-split sequences the per-epoch decoders are fit on (null:
            ``train_sequences``). With ``curve_train_sequences == train_sequences`` and
            ``train.val_sequences`` null, the last epoch's curve entry is the final probe's.
        curve_reps: the representations the per-epoch probe decodes (those the model writes).
        curve_per_step: the per-epoch probe also decodes every step (one decoder per step).
    """

    enabled: bool = True
    train_split: str = "train"
    train_sequences: int | None = 1000
    test_sequences: int | None = None
    test_fraction: float = 0.5
    pool: int = 4
    C: float = 1.0
    max_iter: int = 2000
    per_step: bool = True
    per_step_reps: tuple[str, ...] = ("R_p", "R_v")
    # the learning curve is a report: it reads the model after each epoch and changes nothing it
    # trains (tests/test_train.py), so a run is resumed or reused whatever these are
    curve: bool = dataclasses.field(default=False, metadata={"semantic": False})
    curve_train_sequences: int | None = dataclasses.field(default=500, metadata={"semantic": False})
    curve_reps: tuple[str, ...] = dataclasses.field(default=("R_p", "R_m"), metadata={"semantic": False})
    curve_per_step: bool = dataclasses.field(default=True, metadata={"semantic": False})

    def __post_init__(self) -> None:
        for name in ("per_step_reps", "curve_reps"):
            reps = tuple(getattr(self, name))
            object.__setattr__(self, name, reps)
            if any(r not in keys.REPRESENTATIONS for r in reps) or (name == "curve_reps" and not reps):
                raise ConfigError(f"probe.{name} must name some of {list(keys.REPRESENTATIONS)}, got {list(reps)!r}")
        if self.train_split not in ("train", "test"):
            raise ConfigError(f"probe.train_split must be 'train' or 'test', got {self.train_split!r}")
        for name in ("train_sequences", "test_sequences", "curve_train_sequences"):
            if getattr(self, name) is not None:
                _positive_int("probe", name, getattr(self, name), minimum=2)
        _positive_int("probe", "pool", self.pool, minimum=1)
        _positive_int("probe", "max_iter", self.max_iter, minimum=1)
        if not 0 < self.test_fraction < 1:
            raise ConfigError(f"probe.test_fraction must be in (0, 1), got {self.test_fraction!r}")
        if not self.C > 0:
            raise ConfigError(f"probe.C must be > 0, got {self.C!r}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class ExperimentConfig:
    """The ``experiment`` node of the evaluation suite (``python -m densephys.evaluate
    experiment=<name>``): the keys every experiment has, read by the runner
    (:mod:`densephys.experiments.runner`). ``conf/experiment/<name>.yaml`` sets ``name``, ``title``,
    ``runs`` and ``paper`` and the keys where it differs from these defaults; an experiment's own
    settings (planning's ``trials``, materials' ``svm_C``, ...) are fields of its subclass
    (:data:`EXPERIMENT_CONFIGS`), their values in its YAML. Overridden as ``experiment.<field>=...``.

    Attributes:
        name: the experiment (its module in :mod:`densephys.experiments`).
        title: the heading of its ``<name>.md``.
        runs: the trained runs it uses, ``{env, model}`` each; every one is trained (or reused)
            once per seed.
        paper: the paper's numbers the tables show beside ours (each experiment's own layout).
        seeds: training seeds (model init, batch order) of every run; the datasets are shared.
        results_dir: tables, figures and run records go to ``<results_dir>/<scale>/``.
        train_missing: train the runs not finished yet; false: tabulate the finished runs only
            (``n`` per row), train nothing.
        use_records: a run whose folder is gone is taken from its run record
            ``<results_dir>/<scale>/runs/<run_name>.json`` when that is of the same config (and
            holds this experiment's numbers for the same ``record_products`` settings, where it has
            some); :mod:`densephys.experiments.records`.
        record_products: the experiment's keys that the numbers it keeps in the run records
            depend on (null: it keeps none; its tables need the runs' probe numbers only).
        reuse_trials: experiments with trial caches (planning, the novel task) keep each trial in
            ``<run_dir>/experiments/<name>-<scale>/trials-*.pt`` and a rerun resumes; false:
            recompute every trial.
        jobs: training processes at once (each with cores // jobs threads, its log in
            ``<run folder>/train.log``); 1: the runs one after another in this process.
        run_overrides: extra overrides of every run, per scale name (then the command line's,
            which win); a scale without an entry: each run is the main job of its env and model at
            the scale's own budget.
    """

    name: str
    title: str
    runs: list[dict[str, str]]
    paper: dict[Any, Any] = dataclasses.field(default_factory=dict)
    seeds: tuple[int, ...] = (0, 1, 2)
    results_dir: str = "results"
    train_missing: bool = True
    use_records: bool = True
    record_products: tuple[str, ...] | None = None
    reuse_trials: bool = True
    jobs: int = 1
    run_overrides: dict[str, list[str]] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        def bad(name: str, value: Any, expected: str) -> ConfigError:
            return ConfigError(f"experiment.{name}={value!r}: expected {expected}")

        object.__setattr__(self, "seeds", tuple(self.seeds))
        if self.record_products is not None:
            object.__setattr__(self, "record_products", tuple(self.record_products))
        if not isinstance(self.name, str) or not self.name:
            raise bad("name", self.name, "the experiment's name")
        if not self.seeds or any(isinstance(s, bool) or not isinstance(s, int) for s in self.seeds):
            raise bad("seeds", list(self.seeds), "a non-empty list of integers (training seeds), e.g. experiment.seeds=[0]")
        if not isinstance(self.results_dir, str) or not self.results_dir:
            raise bad("results_dir", self.results_dir, "a folder")
        if isinstance(self.jobs, bool) or not isinstance(self.jobs, int) or self.jobs < 1:
            raise bad("jobs", self.jobs, "an integer >= 1 (training processes at once)")
        if not self.runs or any(not isinstance(r, dict) or set(r) != {"env", "model"} for r in self.runs):
            raise bad("runs", self.runs, "a non-empty list of {env: <env>, model: <model>}")
        for scale, over in self.run_overrides.items():
            if not isinstance(over, list) or not all(isinstance(o, str) and "=" in o for o in over):
                raise bad(f"run_overrides.{scale}", over, "a list of overrides key=value")


@dataclasses.dataclass(frozen=True, kw_only=True)
class MaterialsExperimentConfig(ExperimentConfig):
    """``experiment=materials``: the pixel SVM's sizes (``conf/experiment/materials.yaml``)."""

    train_sequences: int
    train_pixels: int
    test_sequences: int
    test_pixels: int
    tsne_pixels: int
    svm_C: float


@dataclasses.dataclass(frozen=True, kw_only=True)
class ObjectsExperimentConfig(ExperimentConfig):
    """``experiment=objects``: the object counts of the test scenes (``conf/experiment/objects.yaml``)."""

    counts: list[int]


@dataclasses.dataclass(frozen=True, kw_only=True)
class PlanningExperimentConfig(ExperimentConfig):
    """``experiment=planning``: the trials' settings and their per-scale replacements ``by_scale``
    (``conf/experiment/planning.yaml``; checked by :mod:`densephys.experiments.planning`)."""

    families: list[str]
    steps: list[int]
    trials: int
    radius: float | None
    radius_trials: int
    seed: int
    demo_trials: int
    by_scale: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True, kw_only=True)
class NovelTaskExperimentConfig(ExperimentConfig):
    """``experiment=novel_task``: the trials' settings and their per-scale replacements ``by_scale``
    (``conf/experiment/novel_task.yaml``; checked by :mod:`densephys.experiments.novel_task`)."""

    trials: int
    interactions: int
    target_range: list[float] | None
    seed: int
    by_scale: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True, kw_only=True)
class ExplorationExperimentConfig(ExperimentConfig):
    """``experiment=exploration``: the trials' settings and their per-scale replacements ``by_scale``
    (``conf/experiment/exploration.yaml``; checked by :mod:`densephys.experiments.exploration`)."""

    objects: int
    steps: int
    seed: int
    candidates: int
    samples: int
    stride: int
    downstream: bool = True
    by_scale: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("objects", "steps", "candidates", "samples", "stride"):  # before any run is trained
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"experiment.{name}={v!r}: expected an integer >= 1")


EXPERIMENT_CONFIGS: dict[str, type[ExperimentConfig]] = {
    "materials": MaterialsExperimentConfig, "objects": ObjectsExperimentConfig,
    "planning": PlanningExperimentConfig, "novel_task": NovelTaskExperimentConfig,
    "exploration": ExplorationExperimentConfig}
"""The experiments with settings of their own, and their config classes; every other experiment's
node is an :class:`ExperimentConfig`. Each is the structured schema ``densephys_schema/experiment``
(or ``experiment_<name>`` for these), the first default of ``conf/experiment/<name>.yaml``."""


def _positive_int(node: str, name: str, value: Any, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ConfigError(f"{node}.{name} must be an int >= {minimum}, got {value!r}")


def _container(node: Any) -> dict:
    if node is None:
        return {}
    if isinstance(node, DictConfig):
        return OmegaConf.to_container(node, resolve=True)  # type: ignore[return-value]
    return dict(node)


_TYPE_NAMES = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}


def _type_error(hint: Any, value: Any) -> str | None:
    """Why ``value`` does not fit the annotation ``hint`` (None if it fits or cannot be checked)."""
    import types
    import typing

    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        errors = [_type_error(a, value) for a in args if a is not type(None)]
        if any(e is None for e in errors):
            return None
        names = [_TYPE_NAMES.get(a, getattr(a, "__name__", str(a))) for a in args if a is not type(None)]
        return " or ".join(names) + (" or null" if type(None) in args else "")
    if origin in (tuple, list):
        return None if isinstance(value, (list, tuple)) else "a list"
    if hint is bool:
        return None if isinstance(value, bool) else _TYPE_NAMES[bool]
    if hint is int:
        return None if isinstance(value, int) and not isinstance(value, bool) else _TYPE_NAMES[int]
    if hint is float:
        return None if isinstance(value, (int, float)) and not isinstance(value, bool) else _TYPE_NAMES[float]
    if hint is str:
        return None if isinstance(value, str) else _TYPE_NAMES[str]
    return None


def _from_node(cls, node: Any, prefix: str, ignore: tuple[str, ...] = ()) -> Any:
    import typing

    d = {k: v for k, v in _container(node).items() if k not in ignore}
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ConfigError(
            f"unknown config key(s) {[f'{prefix}.{k}' for k in unknown]}; "
            f"{prefix} accepts {sorted(names | set(ignore))}"
        )
    hints = typing.get_type_hints(cls)
    for name, value in d.items():
        expected = _type_error(hints.get(name), value)
        if expected is not None:
            raise ConfigError(f"{prefix}.{name} must be {expected}, got {value!r} ({type(value).__name__})")
    try:
        return cls(**d)
    except ConfigError:
        raise
    except (TypeError, ValueError) as e:
        raise ConfigError(f"bad {prefix} config: {e}") from e


def model_name_from(node: Any) -> str:
    """The registered model the ``model`` node names (its ``name`` key; default ``densephysnet``)."""
    name = _container(node).get("name", "densephysnet")
    if name not in available_models():
        raise ConfigError(f"model.name {name!r} is not a registered model; available: {available_models()} "
                          "(see densephys.models.register_model)")
    return name


def model_config_from(node: Any) -> Any:
    """The config dataclass of the model the ``model`` node names (:func:`model_name_from`).

    E.g. a :class:`~densephys.models.DensePhysNetConfig` for ``densephysnet`` and ``forward``, a
    :class:`~densephys.models.BaselineConfig` for ``inverse`` and ``pushnet``. Unknown keys and
    bad values raise :class:`ConfigError`, naming them (``model.<key>``).
    """
    name = model_name_from(node)
    try:
        return build_config(name, _container(node))
    except ValueError as e:
        raise ConfigError(str(e)) from e


def train_config_from(node: Any) -> TrainConfig:
    return _from_node(TrainConfig, node, "train")


def probe_config_from(node: Any) -> ProbeConfig:
    return _from_node(ProbeConfig, node, "probe")


def experiment_config_from(node: Any) -> ExperimentConfig:
    """The ``experiment`` node as its config class (:data:`EXPERIMENT_CONFIGS` by its ``name``, else
    :class:`ExperimentConfig`), validated: a bad value raises :class:`ConfigError` naming
    ``experiment.<field>``, the value and what was expected."""
    d = _container(node)
    return _from_node(EXPERIMENT_CONFIGS.get(d.get("name"), ExperimentConfig), d, "experiment")


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("train.device=cuda but no CUDA device is available")
    return torch.device(name)


# --------------------------------------------------------------------------------------------
# checkpoints
# --------------------------------------------------------------------------------------------




def non_semantic_fields(cls) -> tuple[str, ...]:
    """The fields of a config dataclass marked ``metadata={"semantic": False}``."""
    return tuple(f.name for f in dataclasses.fields(cls) if f.metadata.get("semantic", True) is False)


def _schema_type(tp):
    """The OmegaConf-typable form of a dataclass field's type: ``Literal`` -> ``str``, tuples -> lists."""
    import typing
    from typing import Any, List, Literal, get_args, get_origin

    origin = get_origin(tp)
    if origin is Literal:
        return str
    if origin is tuple:
        args = [a for a in get_args(tp) if a is not Ellipsis]
        return List[_schema_type(args[0]) if args else Any]
    if origin is typing.Union or type(tp).__name__ == "UnionType":
        args = [a for a in get_args(tp) if a is not type(None)]
        return typing.Optional[_schema_type(args[0]) if len(args) == 1 else Any]
    return tp


def schema_of(cls: type, name: str | None = None) -> type:
    """A hydra structured-config schema of the config dataclass ``cls`` (for the model ``name``,
    which it then also holds): the same fields, types and defaults (the dataclass stays their one home);
    not frozen, so that configs and overrides can set it (values are validated again when the
    dataclass itself is built)."""
    from typing import get_type_hints

    hints = get_type_hints(cls)
    fields = [] if name is None else [("name", str, dataclasses.field(default=name))]
    for f in dataclasses.fields(cls):
        d = f.default
        if f.default_factory is not dataclasses.MISSING:
            default = dataclasses.field(default_factory=f.default_factory)
        elif d is dataclasses.MISSING:  # a required field: ??? in the schema, set by the YAML
            default = dataclasses.field(default="???")
        elif isinstance(d, tuple):
            default = dataclasses.field(default_factory=lambda d=d: list(d))
        else:
            default = dataclasses.field(default=d)
        fields.append((f.name, _schema_type(hints[f.name]), default))
    return dataclasses.make_dataclass(f"{cls.__name__}Schema" + (f"_{name}" if name else ""), fields)
