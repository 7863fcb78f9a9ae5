"""The main job's pipeline, a library: :func:`run` on a composed config.

The app is ``python -m densephys.train env=slide_collide [model=densephysnet]`` (:mod:`densephys.train`).

``model=`` picks any registered model (:mod:`densephys.models.registry`): ``densephysnet``
(default), ``forward``, ``inverse`` or ``pushnet``; its config is ``conf/model/<model>.yaml``
with the scale's sizes from ``conf/model_scale/<model>_<scale>.yaml``.

Stages, each timed (``metrics.json["timings_s"]``):

1. **collect**: the train and test datasets of the config, if missing
   (:func:`densephys.data.splits.collect_splits`; resumable).
2. **load**: both splits into RAM as float32 tensors (:func:`densephys.data.sequences.load_sequences`).
3. **train**: the model on batches of whole train-split sequences
   (:meth:`~densephys.data.sequences.Sequences.training_input`), loss ``model.training_loss``
   (DensePhysNet: sequence mode, every step of a sequence, the memory reset where ``is_init``,
   MSE on the flow of each step), Adam (``train.betas``), lr ``train.lr`` x ``train.lr_decay``
   per epoch; after each epoch a validation on the test split (novel shapes) and a checkpoint.
   Every ``train.log_every`` steps ``history.json`` records the mean loss and, for a model with a
   flow MSE, ``flow_ratio``: that MSE over zero flow's on the same batches, and the mean of the
   loss parts a model reports (``LOGGED_LOSS_PARTS``: ``property_ce``, ``object_mean_mse``, ``what_if_mse``);
   ``metrics.json["zero_flow_plateau"]["left_at_step"]`` is the first step where it fell below
   ``PLATEAU_RATIO`` (0.9; runs can sit at zero flow for a while: :func:`left_zero_flow_at`).
   The validation of a model that predicts flow (``predicts_flow``: densephysnet, forward) is
   the flow endpoint error (EPE) on object pixels (segmentation > 0 at t) beside the zero-flow
   baseline's; of the others (inverse, pushnet) the mean training loss on those sequences in
   eval mode (``history.json`` val entries then carry ``loss`` and ``epe: null``).
4. **probe**: the model is rolled over held-out sequences in eval mode without flow
   supervision; 30-way linear decoders of friction and mass on features of R_p and, where the
   model has one, R_v (bounding-box features of slot 0, segmentation of that step, for feature
   maps; vector representations such as Push-Net's as they are) give D_err at the last step
   and per step (:func:`densephys.analysis.probes.probe_properties`). Where the decoders are trained is
   ``probe.train_split``: ``train`` (default, as the paper): on the first
   ``probe.train_sequences`` train-split sequences (seen by the model in training, their
   labels never), scored on the test split (novel shapes); ``test``: on a
   ``1 - probe.test_fraction`` part of the test split, scored on the rest.
5. **report**: ``metrics.json`` (every final number; ``val`` is the final flow validation on
   the whole test split, or ``{"epe": null, "loss": ...}`` for a model without flow),
   ``report.md`` + PNG plots, wandb (offline by default: config, losses, validation EPEs or
   losses, flow images, probe results, the final checkpoint as an artifact).

Run folder ``<run_dir>/<run_name>/``, by default
``runs/<env>-<scale>/<model>-e<train.epochs>-s<train.seed>/`` (e.g.
``runs/slide_collide-cpu/densephysnet-e7-s0/``; the evaluation suite reuses these folders):
``checkpoint.pt`` (written atomically after every epoch and every ``train.checkpoint_every``
optimizer steps within one: model, model name and config, optimizer, scheduler, epoch, batches of
the current epoch done, global step, RNG states, wandb run id, history), ``metrics.json``
(``model``: name, class, config, parameters, ``macs_per_frame`` for DensePhysNet configs),
``history.json``, ``report.md``, ``*.png``, ``wandb/``, ``hydra/``.

Resuming: rerun the same command. Training continues after the last checkpoint (at an epoch
end, or mid-epoch: the batches of that epoch already trained are skipped), at the same global
step numbers, so a resumed run equals an uninterrupted one (the batch order of epoch ``e``
depends only on ``(train.seed, e)``, and the RNG states are restored).
A checkpoint of another model name or config in the run folder fails the run, naming both.
Extending a finished run to more epochs: the default run name holds the epoch count, so name
the old folder, ``run_name=slide_collide-cpu/densephysnet-e7-s0 train.epochs=10`` (a plain
``train.epochs=10`` starts a new run ``...-e10-s0``). Offline wandb cannot append to an earlier
offline run, so a resumed job starts a new offline run under the *same* run id (kept in the
checkpoint) and logs from the step where the last one stopped (see :mod:`densephys.training.logger`).

A non-finite loss stops the run (exit status 1) with a message naming the step, before any
optimizer step or checkpoint write, so the last good checkpoint stays as it was.
Rerunning a finished run trains no further; it redoes the final validation, probe and report.
Steps an interrupted invocation logged after its last checkpoint are logged again (same step
numbers) by the resumed one; ``history.json`` holds only those of the checkpoint.
``train.debug_nan_at_step`` is a **test hook**: it turns the loss at that global step into NaN.

Several processes: ``torchrun --standalone --nproc_per_node=N -m densephys.train ...`` trains
with DistributedDataParallel (gloo on the CPU, nccl on CUDA): ``train.batch_size`` is the global
batch (it must divide by ``N``), each rank trains its slice of every global batch of the same
shuffled order, and rank 0 alone collects, validates, probes and writes the run folder
(:mod:`densephys.training.distributed`; docs/distributed.md). One process is unchanged.

Config validation: the composed config is in hydra's struct mode, so ``train.epoch=3`` fails
naming the key; the ``model``, ``train`` and ``probe`` nodes are also checked against the
model's config dataclass (:func:`densephys.models.build_config`; e.g.
:class:`~densephys.models.DensePhysNetConfig`), :class:`TrainConfig` and :class:`ProbeConfig`
(``+train.foo=1`` fails too, naming ``train.foo``).
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import math
import os
import random
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from densephys import keys
from densephys.config import (ConfigError, ProbeConfig, TrainConfig, model_config_from, model_name_from,
                              probe_config_from, resolve_device, train_config_from)
from densephys.io import console, write_json
from densephys.models import DensePhysNetConfig, build_model, flops_per_frame
from densephys.training.distributed import (DistributedError, Ranks, Replicas, barrier, collective_errors, on_main,
                                            per_rank_batch, process_group, ranks_from_environment, shard)
from densephys.training.folders import (CHECKPOINT, HISTORY, METRICS, RunInUseError, acquire_run_lock,
                                        config_differences, format_differences, load_checkpoint,
                                        release_run_lock, run_folder, save_checkpoint)

__all__ = [
    "PLATEAU_RATIO",
    "left_zero_flow_at",
    "TrainConfig",
    "ProbeConfig",
    "ConfigError",
    "NonFiniteLossError",
    "DistributedError",
    "model_name_from",
    "model_config_from",
    "train_config_from",
    "probe_config_from",
    "run_folder",
    "run",
    "RunInUseError",
]

class NonFiniteLossError(RuntimeError):
    """The training loss became NaN or infinite."""


def _rng_state() -> dict:
    state = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


# --------------------------------------------------------------------------------------------
# the job
# --------------------------------------------------------------------------------------------


_console = console("densephys.train")
_QUIET = contextvars.ContextVar("densephys_train_quiet", default=False)  # True on torchrun ranks other than 0


def _log(msg: str) -> None:
    """A ``[densephys.train]`` console line (rank 0 alone under torchrun)."""
    if not _QUIET.get():
        _console(msg)


def _flow_images(data, pred: torch.Tensor, count: int) -> list[dict]:
    """Per example sequence and step: depth, ground-truth and predicted flow (numpy)."""
    out = []
    for i in range(min(count, pred.shape[0])):
        for t in range(pred.shape[1]):
            out.append({
                "sequence": int(data.index[i]), "step": t,
                "depth": data.depth[i, t, 0].numpy(),
                "gt": data.flow[i, t].numpy(),
                "pred": pred[i, t].numpy(),
            })
    return out


def run(cfg: DictConfig) -> dict:
    """Run the main job for a composed config; returns the final metrics (see module docs).

    The run folder is locked for the duration (an advisory ``flock`` on ``.run.lock``, released
    when the process ends, however it ends: :func:`~densephys.training.folders.acquire_run_lock`):
    a second process asked for the same run fails at once with :class:`RunInUseError` instead of
    training the same checkpoint twice.

    Under ``torchrun`` (:mod:`densephys.training.distributed`) every rank calls this: rank 0 holds
    the lock for all, writes the run folder and returns the metrics; the other ranks train their
    part of each batch and return ``{}``.
    """
    device = None  # one process: resolved after the lock is taken, as the config is read
    if ranks_from_environment().distributed:  # the process group's backend depends on the device
        device = resolve_device(train_config_from(cfg.train).device)
    with process_group(device) as (ranks, device):
        folder = run_folder(cfg)
        folder.mkdir(parents=True, exist_ok=True)
        holder = f"{os.getpid()}, rank 0 of a torchrun of {ranks.world_size}" if ranks.distributed else None
        lock = on_main(ranks, acquire_run_lock, folder, holder)
        quiet = _QUIET.set(not ranks.is_main)
        try:
            with thread_limits(train_config_from(cfg.train).num_threads), collective_errors(ranks, lambda: _checkpoint_state(folder)):
                return _run(cfg, ranks, device)
        finally:
            _QUIET.reset(quiet)
            if lock is not None:
                release_run_lock(lock)


def _checkpoint_state(folder: Path) -> str:
    """A sentence on the run folder's last checkpoint (for an error message)."""
    path = folder / CHECKPOINT
    if not path.exists():
        return "No checkpoint was written yet."
    return f"The last checkpoint, {path} (global step {_ckpt_step(path)}), is intact."


@dataclasses.dataclass
class Job:
    """What the stages of one invocation of the main job share (:func:`_run` reads top-down)."""

    cfg: DictConfig
    model_name: str
    model_config: Any
    train: TrainConfig
    probe: ProbeConfig
    folder: Path
    device: torch.device
    resolved: dict
    ranks: Ranks = dataclasses.field(default_factory=Ranks)  # this process among torchrun's (one: Ranks())
    replicas: Replicas | None = None  # the model under DDP (torchrun with several ranks), else None
    timings: dict[str, float] = dataclasses.field(default_factory=dict)
    paths: dict[str, Path] | None = None
    train_data: Any = None
    test_data: Any = None
    val_data: Any = None
    model: Any = None
    optimizer: Any = None
    scheduler: Any = None
    epoch: int = 0
    what_if: int = 0  # what-if actions per step in the loss (train.what_if resolved against the data)
    labels: bool = False  # the loss reads the property labels (the supervised upper bound only)
    epoch_batches: int = 0  # batches of epoch ``epoch + 1`` already trained (a mid-epoch checkpoint)
    global_step: int = 0
    train_seconds: float = 0.0
    frames: int = 0
    history: dict[str, list] = dataclasses.field(default_factory=lambda: {"train": [], "val": []})
    run_id: str = ""
    invocations: int = 0
    logger: Any = None

    @property
    def checkpoint(self) -> Path:
        return self.folder / CHECKPOINT


def _run(cfg: DictConfig, ranks: Ranks, device: torch.device) -> dict:
    from densephys.training.logger import RunLogger, make_logger

    t_start = time.perf_counter()
    job = setup_job(cfg, ranks, device)
    stage_datasets(job)
    stage_model(job)
    stage_resume(job)
    stage_distribute(job)
    job.logger = (make_logger(cfg.logger, job.folder, job.run_id, job.resolved, name=str(cfg.run_name))
                  if ranks.is_main else RunLogger("disabled"))
    exit_code = 1
    try:
        stage_fit(job)
        barrier(ranks)  # every rank has trained, rank 0 has written the last checkpoint
        if not ranks.is_main:
            exit_code = 0
            return {}
        final, flow, examples = stage_validate(job)
        probe = stage_probe(job, final)
        job.timings["total_this_invocation"] = time.perf_counter() - t_start
        metrics = stage_report(job, flow, probe, examples)
        exit_code = 0
        return metrics
    finally:
        job.logger.finish(exit_code=exit_code)


@contextlib.contextmanager
def thread_limits(n: int | None):
    """``n`` threads for torch and for the BLAS / OpenMP pools of numpy and scikit-learn (the probe)
    while the block runs (None: leave them); the previous settings come back afterwards. A pool
    wider than the cores that other processes leave free spin-waits: measured here, the oracle's
    boosted trees ran 50x slower with 2 OpenMP threads beside a training process than with 1."""
    if n is None:
        yield
        return
    import sklearn.ensemble  # noqa: F401  (threadpoolctl limits only the libraries already loaded)
    import sklearn.linear_model  # noqa: F401
    from threadpoolctl import threadpool_limits

    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        with threadpool_limits(limits=n):
            yield
    finally:
        torch.set_num_threads(before)


def setup_job(cfg: DictConfig, ranks: Ranks | None = None, device: torch.device | None = None) -> Job:
    """Validate the config nodes (and, under torchrun, that the world size divides
    ``train.batch_size``), make the run folder; ``device``: this rank's (default: ``train.device``)."""
    tcfg = train_config_from(cfg.train)
    ranks = ranks or Ranks()
    device = resolve_device(tcfg.device) if device is None else device
    check_amp(tcfg.amp, device)
    per_rank_batch(tcfg.batch_size, ranks.world_size)
    if not ranks.is_main:  # one set of progress bars: rank 0's
        tcfg = dataclasses.replace(tcfg, progress=False)
    folder = run_folder(cfg)
    folder.mkdir(parents=True, exist_ok=True)
    return Job(cfg=cfg, model_name=model_name_from(cfg.model), model_config=model_config_from(cfg.model), train=tcfg,
               probe=probe_config_from(cfg.probe), folder=folder, device=device,
               resolved=OmegaConf.to_container(cfg, resolve=True), ranks=ranks)


def check_amp(amp: str, device: torch.device) -> None:
    """Refuse ``train.amp=bf16`` where the device has no bfloat16 kernels."""
    if amp != "bf16":
        return
    if device.type == "cpu" and not torch.ops.mkldnn._is_mkldnn_bf16_supported():
        raise ConfigError("train.amp=bf16: this CPU has no bfloat16 support in oneDNN (it needs AVX512-BF16 or "
                          "AMX); use train.amp=off")
    if device.type == "cuda" and not torch.cuda.is_bf16_supported():
        raise ConfigError(f"train.amp=bf16: {torch.cuda.get_device_name(device)} has no bfloat16 support; "
                          "use train.amp=off")


def stage_datasets(job: Job) -> None:
    """1-2. Collect the train and test splits if missing, then load them into RAM (checked whole).

    Under torchrun rank 0 collects and checks the checksums while the others wait; every rank then
    streams the train split from disk (each reads only its part of each batch) and the ranks
    other than 0, which never validate, map the test split without reading it."""
    from densephys.data.sequences import load_sequences
    from densephys.data.splits import collect_splits

    tcfg, timings, ranks = job.train, job.timings, job.ranks
    t0 = time.perf_counter()
    job.paths = on_main(ranks, collect_splits, job.cfg, progress=tcfg.progress, share=True)
    timings["collect"] = time.perf_counter() - t0
    _log(f"datasets: train {job.paths['train']}, test {job.paths['test']} ({timings['collect']:.1f} s)")
    t0 = time.perf_counter()
    stream_train = tcfg.stream_data or ranks.distributed
    stream_test = tcfg.stream_data or not ranks.is_main

    def load(verify: bool) -> None:
        job.train_data = load_sequences(job.paths["train"], tcfg.max_train_sequences, stream=stream_train,
                                        verify=verify)
        job.test_data = load_sequences(job.paths["test"], stream=stream_test, verify=verify)

    on_main(ranks, load, True)  # rank 0 checks the checksums once for all
    if not ranks.is_main:
        load(False)
    res = job.train_data.resolution
    if hasattr(job.model_config, "image_size") and tuple(job.model_config.image_size) != res:
        job.model_config = dataclasses.replace(job.model_config, image_size=res)
    timings["load"] = time.perf_counter() - t0
    where = "streamed from disk" if stream_train == stream_test else "train split streamed from disk"
    _log(f"loaded {len(job.train_data)} train / {len(job.test_data)} test sequences of {job.train_data.steps} steps "
         f"at {res[0]}x{res[1]} ({(job.train_data.nbytes() + job.test_data.nbytes()) / 2**20:.0f} MiB as float32"
         + (f", {where}" if stream_train else ", in RAM") + f", {timings['load']:.1f} s)")
    job.val_data = (job.test_data if tcfg.val_sequences is None
                    else job.test_data.select(slice(0, tcfg.val_sequences)))


def stage_model(job: Job) -> None:
    """The model (seeded by ``train.seed``), Adam and the per-epoch lr decay."""
    from densephys.training.logger import new_run_id

    tcfg = job.train
    torch.manual_seed(tcfg.seed)
    model, job.model_config = build_model(job.model_name, job.model_config)
    job.model = model.to(job.device)
    job.optimizer = torch.optim.Adam(job.model.parameters(), lr=tcfg.lr, betas=tcfg.betas,
                                     weight_decay=tcfg.weight_decay)
    job.scheduler = make_scheduler(job.optimizer, tcfg)
    job.run_id = new_run_id()
    job.what_if = resolve_what_if(job)
    job.labels = bool(getattr(job.model, "reads_labels", False))
    if job.labels:
        _log("SUPERVISED: the loss reads the property labels (model.property_head_weight > 0): an upper "
             "bound, not the paper's self-supervised model")


def resolve_what_if(job: Job) -> int:
    """``train.what_if`` against the train split's what-if actions and the model's loss: the
    count the loss uses (``null``: all there are, for a model with a what-if loss)."""
    from densephys.data.collect import DatasetMismatchError

    stored, asked = job.train_data.what_if_count, job.train.what_if
    reads = bool(getattr(job.model, "reads_what_if", False))
    if asked is None:
        asked = stored if reads else 0
    elif asked > 0 and not reads:
        raise ConfigError(f"train.what_if={asked}: model {job.model_name!r} has no what-if loss; expected 0 or null")
    if asked > stored:
        raise DatasetMismatchError(
            f"train.what_if={asked}: {job.paths['train']} holds {stored} what-if action(s) per step "
            f"(env.task.what_if_actions={stored} at collection); expected at most {stored}: collect with "
            f"env.task.what_if_actions>={asked} into another data_dir, or lower train.what_if")
    if asked:
        _log(f"what-if supervision: the loss adds {asked} what-if action(s) per step to the executed one")
    return asked


def lr_factor(tcfg: TrainConfig, epoch: int) -> float:
    """The learning rate of epoch ``epoch`` (0-based) as a multiple of ``train.lr``."""
    if tcfg.lr_schedule == "exponential":
        return tcfg.lr_decay ** epoch
    floor = tcfg.lr_min / tcfg.lr
    return floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * min(epoch, tcfg.epochs) / max(tcfg.epochs, 1)))


def make_scheduler(optimizer: torch.optim.Optimizer, tcfg: TrainConfig):
    """The per-epoch schedule of ``train.lr_schedule`` (stepped at every epoch's end)."""
    if tcfg.lr_schedule == "exponential":  # the paper's; the checkpoints of every earlier run hold its state
        return torch.optim.lr_scheduler.ExponentialLR(optimizer, gamma=tcfg.lr_decay)
    return torch.optim.lr_scheduler.LambdaLR(optimizer, lambda epoch: lr_factor(tcfg, epoch))


def _with_defaults(stored: dict, config_cls) -> dict:
    """A checkpoint's model config with the fields added to ``config_cls`` since it was saved
    set to their defaults (the behaviour the run was trained with)."""
    out = dict(stored)
    for f in dataclasses.fields(config_cls):
        if f.name not in out and f.default is not dataclasses.MISSING:
            out[f.name] = f.default
    return out


def stage_resume(job: Job) -> None:
    """Continue from the run folder's checkpoint, refusing one of another model or config."""
    mname, mcfg, ckpt_path = job.model_name, job.model_config, job.checkpoint
    if ckpt_path.exists():
        ckpt = load_checkpoint(ckpt_path)
        if ckpt.get("model_name", "densephysnet") != mname:
            raise ConfigError(
                f"{ckpt_path} holds a checkpoint of model {ckpt.get('model_name', 'densephysnet')!r}, "
                f"not model.name={mname!r}; use another run_name or delete the run folder")
        stored = _with_defaults(ckpt["model_config"], type(mcfg))
        if stored != dataclasses.asdict(mcfg):
            diffs = {k: (stored.get(k), v) for k, v in dataclasses.asdict(mcfg).items() if stored.get(k) != v}
            raise ConfigError(
                f"{ckpt_path} holds a checkpoint of another {mname} config than this run's: "
                + ", ".join(f"{k}: {a!r} there, {b!r} asked" for k, (a, b) in diffs.items())
                + "; use another run_name or delete the run folder")
        if "config" in ckpt:  # checkpoints of every version since the config was stored
            diffs = config_differences(ckpt["config"], job.resolved, ignore=("train.epochs", "probe"))
            if diffs:
                raise ConfigError(
                    f"{ckpt_path} was trained with another config than this run's: {format_differences(diffs)}; "
                    "resuming would mix the two. Use another run_name or delete the run folder "
                    "(only train.epochs and probe.* may change when a run is resumed)")
        job.model.load_state_dict(ckpt["model"])
        job.optimizer.load_state_dict(ckpt["optimizer"])
        job.scheduler.load_state_dict(ckpt["scheduler"])
        job.epoch, job.global_step = int(ckpt["epoch"]), int(ckpt["global_step"])
        job.epoch_batches = int(ckpt.get("epoch_batches", 0))
        job.train_seconds = float(ckpt.get("train_seconds", 0.0))
        job.history = ckpt["history"]
        job.run_id = ckpt["wandb_run_id"]
        job.invocations = int(ckpt.get("invocations", 0))
        _set_rng_state(ckpt["rng"])
        within = f" and {job.epoch_batches} batch(es) of epoch {job.epoch + 1}" if job.epoch_batches else ""
        _log(f"resumed from {ckpt_path}: epoch {job.epoch}{within}, global step {job.global_step}, run id {job.run_id}")
    job.invocations += 1
    num_params = sum(p.numel() for p in job.model.parameters())
    macs = _macs(job)
    sizes = f", {macs / 1e6:.1f} MMAC/frame, memory={mcfg.memory}" if macs is not None else ""
    _log(f"model {mname} ({type(job.model).__name__}): {num_params / 1e3:.0f}k parameters{sizes}, "
         f"device {job.device}, {torch.get_num_threads()} threads")


def stage_distribute(job: Job) -> None:
    """Under torchrun: the model under DDP (:class:`~densephys.training.distributed.Replicas`),
    after the resume so that every rank starts from the checkpoint's parameters."""
    ranks = job.ranks
    if not ranks.distributed:
        return
    job.replicas = Replicas(job.model, ranks, job.device)
    _log(f"torchrun: {ranks.world_size} ranks ({ranks.backend}), {per_rank_batch(job.train.batch_size, ranks.world_size)} "
         f"of the {job.train.batch_size} sequences of each batch per rank; rank 0 validates and writes the run folder"
         + (f"; {job.replicas.note}" if job.replicas.note else ""))


def _macs(job: Job) -> int | None:
    if not isinstance(job.model_config, DensePhysNetConfig):
        return None
    return flops_per_frame(job.model_config, *job.train_data.resolution)


def stage_fit(job: Job) -> None:
    """3. Train epoch by epoch up to ``train.epochs``; validate and checkpoint after each (and
    every ``train.checkpoint_every`` steps within one)."""
    t0 = time.perf_counter()
    while job.epoch < job.train.epochs:
        t_epoch = time.perf_counter()
        _train_epoch(job, t_epoch)
        epoch_s = time.perf_counter() - t_epoch
        job.scheduler.step()
        job.epoch += 1
        job.epoch_batches = 0
        if job.ranks.is_main:  # the others go on to the next epoch and wait for rank 0 in its first step
            job.history["val"].append(_validate_epoch(job, epoch_s))
        job.train_seconds += time.perf_counter() - t_epoch
        if job.ranks.is_main:
            _save_checkpoint(job)
    job.timings["train"] = time.perf_counter() - t0


PLATEAU_RATIO = 0.9


def left_zero_flow_at(train_history: list[dict], ratio: float = PLATEAU_RATIO) -> int | None:
    """The first logged step whose training flow MSE is below ``ratio`` of zero flow's on the same
    batches (``flow_ratio`` of ``history.json``): where a run left the zero-flow plateau.

    ``None`` when no entry gets there, or the history has no ``flow_ratio`` (a model without
    flow, or a run logged before it was recorded).
    """
    for entry in train_history:
        if entry.get("flow_ratio") is not None and entry["flow_ratio"] < ratio:
            return int(entry["step"])
    return None


def _train_epoch(job: Job, t_epoch: float) -> None:
    """One pass over the train split in the batch order of ``(train.seed, epoch)``, from batch
    ``job.epoch_batches`` on (the earlier ones were trained before a mid-epoch checkpoint)."""
    from tqdm.auto import tqdm

    from densephys.data.sequences import iterate_batches

    tcfg, model, data = job.train, job.model, job.train_data
    model.train()
    gen = torch.Generator().manual_seed(tcfg.seed * 100003 + job.epoch)
    steps_per_epoch = math.ceil(len(data) / tcfg.batch_size)
    done, every = job.epoch_batches, tcfg.checkpoint_every
    bar = tqdm(total=steps_per_epoch, initial=done, desc=f"epoch {job.epoch + 1}/{tcfg.epochs}", unit="batch",
               disable=not tcfg.progress, dynamic_ncols=True)
    running = _RunningLog(lr=job.optimizer.param_groups[0]["lr"])
    for b, idx in enumerate(iterate_batches(len(data), tcfg.batch_size, generator=gen)):
        if b < done:  # trained before the checkpoint this run resumed from
            continue
        mine, real = shard(idx, job.ranks)  # this rank's part of the batch (all of it for one process)
        batch = data.training_input(mine, job.device, what_if=job.what_if, labels=job.labels)
        value, stats = _optimizer_step(job, batch, real)
        job.epoch_batches = b + 1
        job.frames += idx.numel() * data.steps
        running.add(value, idx.numel() * data.steps, stats, batch, model.predicts_flow)
        if job.global_step % tcfg.log_every == 0:
            running.flush(job)
        bar.update(1)
        bar.set_postfix(loss=f"{value:.4f}")
        if every and job.epoch_batches % every == 0 and job.epoch_batches < steps_per_epoch and job.ranks.is_main:
            _save_checkpoint(job, train_seconds=job.train_seconds + time.perf_counter() - t_epoch)
    bar.close()


def _optimizer_step(job: Job, batch, real: bool = True) -> tuple[float, dict]:
    """The loss of ``batch``, its gradient and one optimizer step; a non-finite loss or gradient
    norm stops the run before the step. Returns the loss value and the model's loss statistics.
    Under torchrun ``batch`` is this rank's part (``real``: False for a stand-in that weighs
    nothing), the value and statistics are the global batch's and DDP averages the gradients."""
    tcfg, model, replicas = job.train, job.model, job.replicas
    with torch.autocast(device_type=job.device.type, dtype=torch.bfloat16, enabled=tcfg.amp == "bf16"):
        loss, stats = model.training_loss(batch) if replicas is None else replicas.training_loss(batch)
    loss = loss.float()
    if tcfg.debug_nan_at_step is not None and job.global_step + 1 == tcfg.debug_nan_at_step:
        loss = loss * float("nan")  # test hook (see TrainConfig)
    if replicas is None:
        value = float(loss.detach())
    else:  # the global loss, so that every rank stops at the same step
        loss, value, stats = replicas.reduce(loss, stats, batch, real)
    if not math.isfinite(value):
        _stop_non_finite(job, f"training loss ({value})")
    job.optimizer.zero_grad(set_to_none=True)
    loss.backward()
    # the global gradient norm (clipped where train.grad_clip says): a non-finite one stops the run
    # before the step, as a non-finite loss does
    grad_norm = float(torch.nn.utils.clip_grad_norm_(
        model.parameters(), tcfg.grad_clip if tcfg.grad_clip is not None else math.inf))
    if not math.isfinite(grad_norm):
        _stop_non_finite(job, f"gradient norm ({grad_norm})")
    job.optimizer.step()
    job.global_step += 1
    return value, stats


# parts of a model's training loss, beside the total, that the history and the logger keep (their mean
# over the logged steps): the supervised bound's cross-entropy, the object-mean part, the what-ifs' MSE
LOGGED_LOSS_PARTS = ("property_ce", "object_mean_mse", "what_if_mse")


class _RunningLog:
    """The training losses since the last logged step: their mean, the frames per second and the
    flow MSE against zero flow's on the same batches, written to the history, the logger and the
    console every ``train.log_every`` steps (:meth:`flush`)."""

    def __init__(self, lr: float):
        self.lr = lr
        self._reset(time.perf_counter())

    def _reset(self, now: float) -> None:
        self.loss, self.n, self.frames, self.t = 0.0, 0, 0, now
        self.mse, self.zero = 0.0, 0.0  # plain flow MSE and the zero-flow MSE of the same batches
        self.parts: dict[str, float] = {}  # the loss's other parts a model reports (e.g. property_ce)

    def add(self, value: float, frames: int, stats: dict, batch, predicts_flow: bool) -> None:
        if predicts_flow and "mse" in stats:
            self.mse += float(stats["mse"])
            self.zero += (float(stats["zero_mse"]) if "zero_mse" in stats  # the global batch's, under torchrun
                          else float(batch.get(keys.NEXT_FLOW).float().square().mean()))
        for name in LOGGED_LOSS_PARTS:
            if name in stats:
                self.parts[name] = self.parts.get(name, 0.0) + float(stats[name])
        self.loss += value
        self.n += 1
        self.frames += frames

    def flush(self, job: Job) -> None:
        mean = self.loss / self.n
        now = time.perf_counter()
        fps = self.frames / max(now - self.t, 1e-9)
        entry = {"step": job.global_step, "epoch": job.epoch + 1, "loss": mean, "lr": self.lr, "frames_per_s": fps}
        if self.zero > 0:
            entry["flow_ratio"] = self.mse / self.zero
        entry.update({name: total / self.n for name, total in self.parts.items()})
        job.history["train"].append(entry)
        job.logger.log({f"train/{k}": v for k, v in entry.items() if k != "step"}, step=job.global_step)
        if not job.train.progress:
            ratio = f" ({entry['flow_ratio']:.3f} of zero flow's MSE)" if "flow_ratio" in entry else ""
            _log(f"step {job.global_step}: loss {mean:.4f}{ratio}, {fps:.0f} frames/s")
        self._reset(now)


def _stop_non_finite(job: Job, what: str) -> None:
    """Raise :class:`NonFiniteLossError` for the step about to be taken, naming the last good checkpoint."""
    ckpt_path = job.checkpoint
    raise NonFiniteLossError(
        f"non-finite {what} at global step {job.global_step + 1} (epoch {job.epoch + 1}); stopping. The last "
        "good checkpoint " + (f"({ckpt_path}, epoch {job.epoch}, step {_ckpt_step(ckpt_path)}) is left untouched."
                              if ckpt_path.exists() else "does not exist (no epoch finished)."))


def _validate_epoch(job: Job, epoch_s: float) -> dict:
    """The per-epoch validation entry of ``history.json`` (flow EPE, or the loss of a model without
    flow), with the learning curve's probe record where ``probe.curve`` is on (:func:`curve_probe`)."""
    from densephys.training.pictures import flow_strip
    from densephys.training.validation import evaluate_loss, extract_representations

    tcfg, model, val_data, logger, step = job.train, job.model, job.val_data, job.logger, job.global_step
    curve = job.probe.enabled and job.probe.curve
    if model.predicts_flow:
        val_out = extract_representations(model, val_data, batch_size=tcfg.eval_batch_size, features=curve,
                                          pool=job.probe.pool, progress=tcfg.progress, desc="validate",
                                          keep_predictions=1 if logger.enabled else 0)
        val = val_out["flow"]
        if logger.enabled:
            strip = flow_strip(val_data.flow[0].numpy(), val_out["pred_flow"][0].numpy())
            logger.log_images({"val/flow": strip}, step=step,
                              captions={"val/flow": f"test sequence {int(val_data.index[0])}: ground truth "
                                        "(top) vs predicted (bottom) flow per step; hue = direction"})
        logger.log({"val/epe": val["epe"], "val/zero_flow_epe": val["zero_flow_epe"], "val/epe_ratio": val["epe_ratio"],
                    "val/mse": val["mse"], "train/epoch_seconds": epoch_s}, step=step)
        _log(f"epoch {job.epoch}: step {step}, {epoch_s:.0f} s, val EPE {val['epe']:.3f} px "
             f"(zero flow {val['zero_flow_epe']:.3f}, ratio {val['epe_ratio']:.3f})")
        entry = {"epoch": job.epoch, "step": step, "epe": val["epe"], "zero_flow_epe": val["zero_flow_epe"],
                 "epe_ratio": val["epe_ratio"], "mse": val["mse"], "epoch_seconds": epoch_s,
                 "train_seconds": job.train_seconds + epoch_s}
        if curve:
            entry["probe"] = curve_probe(job, val_out)
        return entry
    val_loss = evaluate_loss(model, val_data, batch_size=tcfg.eval_batch_size, progress=tcfg.progress)
    logger.log({"val/loss": val_loss, "train/epoch_seconds": epoch_s}, step=step)
    _log(f"epoch {job.epoch}: step {step}, {epoch_s:.0f} s, val loss {val_loss:.4f} "
         f"(training loss on {len(val_data)} test sequences, eval mode)")
    return {"epoch": job.epoch, "step": step, "loss": val_loss, "epe": None, "epoch_seconds": epoch_s}


CURVE_FIELDS = {"d_err": "d_err", "ridge": "ridge_abs_bin_error", "steps_mean_d_err": "steps_mean_d_err",
                "steps_mean_ridge": "ridge_steps_mean_abs_bin_error"}
"""The per-epoch probe record's fields and the final probe's names of the same numbers."""


def curve_probe(job: Job, val_out: dict) -> dict:
    """The learning curve's probe of one epoch: 30-way decoders and the ridge read-out of each of
    ``probe.curve_reps`` that the model writes, fit on the first ``probe.curve_train_sequences``
    train-split sequences and scored on the epoch's validation sequences (``val_out``, the features
    of the fixed validation subset), at the last step, on the steps averaged and (with
    ``probe.curve_per_step``) at every step. Returns ``{rep: {prop: {"d_err", "ridge",
    "steps_mean_d_err", "steps_mean_ridge", "per_step_d_err" [T], "per_step_ridge" [T]}},
    "middle": {prop: predict-the-middle's D_err on the scored labels}, "seconds": float}``.
    """
    from densephys.analysis.probes import d_err_middle, probe_properties
    from densephys.training.validation import extract_representations

    t0 = time.perf_counter()
    pcfg, tcfg = job.probe, job.train
    n_fit = pcfg.train_sequences if pcfg.curve_train_sequences is None else pcfg.curve_train_sequences
    fit_data = job.train_data if n_fit is None else job.train_data.select(slice(0, min(n_fit, len(job.train_data))))
    fit = extract_representations(job.model, fit_data, batch_size=tcfg.eval_batch_size, pool=pcfg.pool,
                                  progress=tcfg.progress, desc="curve probe fit split")
    reps = [r for r in pcfg.curve_reps if r in fit and r in val_out]
    if not reps:
        raise ConfigError(f"probe.curve_reps={list(pcfg.curve_reps)!r}: model {job.model_name} writes none of them "
                          f"(it writes {[r for r in keys.REPRESENTATIONS if r in fit]})")
    labels = ("mass_bin", "friction_bin")

    def pick(d: dict, rep: str) -> dict:
        return {"R_p": d[rep], **{k: d[k] for k in labels}}  # probe_properties decodes "R_p" (+ "R_v")

    out: dict[str, Any] = {}
    for rep in reps:
        res = probe_properties(pick(fit, rep), pick(val_out, rep), C=pcfg.C, max_iter=pcfg.max_iter,
                               per_step=pcfg.curve_per_step, per_step_reps=("R_p",),
                               workers=torch.get_num_threads())
        out[rep] = {}
        for prop in ("friction", "mass"):
            last = res["last_step"]["R_p"][prop]
            rec = {name: float(last[field]) for name, field in CURVE_FIELDS.items()}
            if pcfg.curve_per_step:
                rec["per_step_d_err"] = res["per_step"]["R_p"][prop]
                rec["per_step_ridge"] = res["per_step_ridge"]["R_p"][prop]
            out[rep][prop] = rec
    out["middle"] = {prop: float(d_err_middle(val_out[f"{prop}_bin"])) for prop in ("friction", "mass")}
    out["num_fit"], out["num_scored"] = len(fit_data), int(len(val_out["mass_bin"]))
    out["seconds"] = time.perf_counter() - t0
    job.logger.log({f"curve/{rep}_{prop}_{name}": out[rep][prop][name] for rep in reps
                    for prop in ("friction", "mass") for name in CURVE_FIELDS}, step=job.global_step)
    _log(f"epoch {job.epoch} curve probe ({out['seconds']:.0f} s; middle {out['middle']['friction']:.2f} / "
         f"{out['middle']['mass']:.2f}): " + "; ".join(
             f"{rep} D_err {out[rep]['friction']['d_err']:.2f} / {out[rep]['mass']['d_err']:.2f}, ridge "
             f"{out[rep]['friction']['ridge']:.2f} / {out[rep]['mass']['ridge']:.2f}, steps averaged ridge "
             f"{out[rep]['friction']['steps_mean_ridge']:.2f} / {out[rep]['mass']['steps_mean_ridge']:.2f}"
             for rep in reps))
    return out


def _save_checkpoint(job: Job, train_seconds: float | None = None) -> None:
    """Checkpoint the job (``train_seconds``: the training time so far, when mid-epoch)."""
    save_checkpoint(job.checkpoint, {
        "model": job.model.state_dict(), "optimizer": job.optimizer.state_dict(),
        "scheduler": job.scheduler.state_dict(), "epoch": job.epoch, "epoch_batches": job.epoch_batches,
        "global_step": job.global_step,
        "rng": _rng_state(), "wandb_run_id": job.run_id, "invocations": job.invocations,
        "model_name": job.model_name, "model_config": dataclasses.asdict(job.model_config),
        "train_seconds": job.train_seconds if train_seconds is None else train_seconds, "history": job.history, "config": job.resolved,
    })
    write_json(job.folder / HISTORY, job.history)


def stage_validate(job: Job) -> tuple[dict, dict, list[dict]]:
    """The final pass over the whole test split: flow metrics (or the loss), representations for
    the probe, example flows for the report. Returns ``(representations, val metrics, examples)``."""
    from densephys.training.validation import evaluate_loss, extract_representations

    tcfg, pcfg, test_data = job.train, job.probe, job.test_data
    t0 = time.perf_counter()
    final = extract_representations(job.model, test_data, batch_size=tcfg.eval_batch_size, pool=pcfg.pool,
                                    features=pcfg.enabled, progress=tcfg.progress, desc="test split",
                                    keep_predictions=tcfg.flow_examples)
    flow = final["flow"]
    examples = []
    if flow is not None:
        _log(f"final val EPE {flow['epe']:.3f} px on object pixels vs zero flow {flow['zero_flow_epe']:.3f} "
             f"(ratio {flow['epe_ratio']:.3f}); object motion error {flow['object_motion_error']:.3f} px vs zero "
             f"flow {flow['object_motion_zero_flow']:.3f}")
        examples = _flow_images(test_data, final["pred_flow"], tcfg.flow_examples) if tcfg.flow_examples else []
    else:
        flow = {"epe": None, "loss": evaluate_loss(job.model, test_data, batch_size=tcfg.eval_batch_size,
                                                   progress=tcfg.progress, desc="test split loss")}
        _log(f"final val loss {flow['loss']:.4f} (training loss on {len(test_data)} test sequences, eval mode; "
             f"model {job.model_name} predicts no flow)")
    job.timings["validate"] = time.perf_counter() - t0
    return final, flow, examples


def stage_probe(job: Job, final: dict) -> dict | None:
    """4. The 30-way decoders of friction and mass on R_p (and R_v), last step and per step."""
    from densephys.analysis.probes import probe_properties
    from densephys.training.validation import extract_representations

    if not job.probe.enabled:
        return None
    t0 = time.perf_counter()
    probe = run_probe(job.model, job.probe, job.train, job.train_data, final, extract_representations,
                       probe_properties)
    job.timings["probe"] = time.perf_counter() - t0
    _log("probe D_err (last step): "
         + "; ".join(f"{rep} friction {v['friction']['d_err']:.2f} mass {v['mass']['d_err']:.2f}"
                     for rep, v in probe["last_step"].items())
         + f"; random {probe['random']:.2f}, middle {probe['middle']:.2f} ({job.timings['probe']:.0f} s)")
    if all("ridge_abs_bin_error" in v[p] for v in probe["last_step"].values() for p in ("friction", "mass")):
        first = next(iter(probe["last_step"].values()))
        _log(f"probe ridge |bin error| (last step; predict-the-middle on these labels friction "
             f"{first['friction']['middle']:.2f}, mass {first['mass']['middle']:.2f}): " + "; ".join(f"{rep} friction {v['friction']['ridge_abs_bin_error']:.2f} mass "
                                 f"{v['mass']['ridge_abs_bin_error']:.2f}" for rep, v in probe["last_step"].items()))
    if all("ridge_steps_mean_abs_bin_error" in v[p] for v in probe["last_step"].values() for p in ("friction", "mass")):
        _log("probe ridge |bin error| of the features averaged over all steps (a memory check): " + "; ".join(
            f"{rep} friction {v['friction']['ridge_steps_mean_abs_bin_error']:.2f} mass "
            f"{v['mass']['ridge_steps_mean_abs_bin_error']:.2f}" for rep, v in probe["last_step"].items()))
    if all("steps_mean_d_err" in v[p] for v in probe["last_step"].values() for p in ("friction", "mass")):
        _log("probe D_err of the features averaged over all steps: " + "; ".join(
            f"{rep} friction {v['friction']['steps_mean_d_err']:.2f} mass {v['mass']['steps_mean_d_err']:.2f}"
            for rep, v in probe["last_step"].items()))
    for rep, v in (probe.get("per_step_ridge") or {}).items():
        _log(f"probe ridge |bin error| of {rep} per step: " + "; ".join(
            f"{prop} " + " ".join(f"{x:.2f}" for x in v[prop]) for prop in ("friction", "mass")))
    return probe


def stage_report(job: Job, flow: dict, probe: dict | None, examples: list[dict]) -> dict:
    """5. ``metrics.json``, ``report.md`` with its plots, and the final wandb entries."""
    from densephys.training import report as report_mod

    cfg, timings, model = job.cfg, job.timings, job.model
    train_fps = job.frames / timings["train"] if job.frames else None
    metrics = {
        "env": str(cfg.env.name), "scale": str(cfg.scale.name), "run_name": str(cfg.run_name),
        "run_id": job.run_id, "invocations": job.invocations,
        "epochs": job.epoch, "global_step": job.global_step,
        "train_sequences": len(job.train_data), "test_sequences": len(job.test_data),
        "steps_per_sequence": job.train_data.steps, "resolution": list(job.train_data.resolution),
        "model": {"name": job.model_name, "class": type(model).__name__,
                  "config": dataclasses.asdict(job.model_config), "predicts_flow": bool(model.predicts_flow),
                  "parameters": sum(p.numel() for p in model.parameters()), "macs_per_frame": _macs(job)},
        "device": str(job.device), "threads": torch.get_num_threads(),
        **({"world_size": job.ranks.world_size, "backend": job.ranks.backend} if job.ranks.distributed else {}),
        "timings_s": timings, "train_seconds_all_invocations": job.train_seconds,
        "train_frames_per_s": train_fps,
        "zero_flow_plateau": {"ratio": PLATEAU_RATIO, "left_at_step": left_zero_flow_at(job.history["train"])},
        "val": flow, "val_history": job.history["val"], "probe": probe,
        "config": job.resolved,
    }
    t0 = time.perf_counter()
    write_json(job.folder / METRICS, metrics)
    figures = report_mod.write_report(job.folder, metrics, job.history, examples)
    metrics["timings_s"]["report"] = time.perf_counter() - t0
    write_json(job.folder / METRICS, metrics)
    _log_final(job.logger, metrics, figures, job.checkpoint, job.global_step)
    _log(f"done in {timings['total_this_invocation']:.0f} s: {job.folder / 'report.md'}")
    return metrics


def _ckpt_step(path: Path) -> int | str:
    try:
        return int(load_checkpoint(path)["global_step"])
    except Exception:  # noqa: BLE001 - only for a message
        return "?"


def run_probe(model, pcfg: ProbeConfig, tcfg: TrainConfig, train_data, final, extract, probe_fn):
    """The property probe of ``probe_fn`` on the representations ``final`` of the scored sequences
    (``extract``'s output), its decoders fit on ``train_data`` or on part of ``final`` as
    ``pcfg.train_split`` says; returns the probe's record (``metrics.json``'s ``probe``)."""
    if pcfg.test_sequences is not None:
        final = {k: (v[: pcfg.test_sequences] if isinstance(v, (np.ndarray, torch.Tensor)) else v)
                 for k, v in final.items()}
    if pcfg.train_split == "train":
        fit_data = train_data if pcfg.train_sequences is None else train_data.select(slice(0, pcfg.train_sequences))
        fit = extract(model, fit_data, batch_size=tcfg.eval_batch_size, pool=pcfg.pool, progress=tcfg.progress,
                      desc="probe train split")
        score = final
        where = f"fit on {len(fit_data)} train-split sequences, scored on {len(score['R_p'])} test-split sequences"
    else:
        n = len(final["R_p"])
        n_test = max(1, int(round(n * pcfg.test_fraction)))
        n_fit = n - n_test
        if n_fit < 2:
            raise ConfigError(f"probe.train_split=test needs more test sequences (have {n})")
        cut = {k: v for k, v in final.items() if k in ("R_p", "R_v", "mass_bin", "friction_bin", "material")}
        fit = {k: v[:n_fit] for k, v in cut.items()}
        score = {k: v[n_fit:] for k, v in cut.items()}
        where = f"fit on {n_fit} test-split sequences, scored on the other {n_test}"
    # the decoders are fitted as many at a time as torch has threads, each on one BLAS thread
    res = probe_fn(fit, score, C=pcfg.C, max_iter=pcfg.max_iter, per_step=pcfg.per_step,
                   per_step_reps=pcfg.per_step_reps, workers=torch.get_num_threads())
    res["protocol"] = where
    res["pool"] = pcfg.pool
    res["feature_dim"] = int(fit["R_p"].shape[-1])
    res["feature_kind"] = dict(final.get("feature_kind", {}))
    return res


def _log_final(logger, metrics: dict, figures: dict, ckpt_path: Path, step: int) -> None:
    if not logger.enabled:
        return
    flow = metrics["val"]
    if flow.get("epe") is not None:
        summary = {"final/val_epe": flow["epe"], "final/zero_flow_epe": flow["zero_flow_epe"],
                   "final/epe_ratio": flow["epe_ratio"]}
    else:
        summary = {"final/val_loss": flow["loss"]}
    probe = metrics.get("probe")
    if probe:
        for rep, res in probe["last_step"].items():
            for prop in ("friction", "mass"):
                summary[f"probe/{rep}_{prop}_d_err"] = res[prop]["d_err"]
        summary["probe/random"] = probe["random"]
        summary["probe/middle"] = probe["middle"]
        per = probe.get("per_step") or {}
        reps = [r for r in ("R_p", "R_v") if r in per]
        if reps:
            rows = [[t, *(per[r][prop][t] for r in reps for prop in ("friction", "mass"))]
                    for t in range(len(per[reps[0]]["friction"]))]
            logger.log_table("probe/d_err_per_step",
                             ["step", *(f"{r} {prop}" for r in reps for prop in ("friction", "mass"))],
                             rows, step=step)
    logger.log(summary, step=step)
    logger.summary(summary)
    images = {f"report/{name}": path for name, path in figures.items()}
    if images:
        logger.log_images(images, step=step)
    logger.log_artifact(ckpt_path, name=f"checkpoint-{metrics['run_name']}", type="model",
                        metadata={"epoch": metrics["epochs"], "global_step": metrics["global_step"]})
