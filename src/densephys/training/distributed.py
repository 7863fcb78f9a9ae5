"""Training on several processes: ``torchrun`` and DistributedDataParallel, a library.

``torchrun --nproc_per_node=N -m densephys.train ...`` starts ``N`` copies of the main job, one per
*rank*; torchrun's environment (``WORLD_SIZE``, ``RANK``, ``LOCAL_RANK``, ``MASTER_ADDR``,
``MASTER_PORT``) tells each which it is (:func:`ranks_from_environment`). Without it, or with
``N = 1``, nothing here runs: the job is the single process it always was, bit for bit.

The contract (:mod:`densephys.training.pipeline` follows it, docs/distributed.md explains it):

- **process group**: gloo on the CPU, nccl on CUDA, rank ``r`` on GPU ``LOCAL_RANK``
  (:func:`process_group`).
- **batches**: ``train.batch_size`` is the *global* batch; it must divide by the world size
  (:func:`per_rank_batch`). Every rank draws the same shuffled order from the same seeded
  generator and trains its slice of each global batch (:func:`shard`), so ``N`` ranks x ``B / N``
  see exactly the sequences one process sees with batch ``B``. A short last batch is split as
  evenly as it goes; a rank left without a sequence runs a stand-in that weighs nothing.
- **gradients**: the model's loss is wrapped in an ``nn.Module`` (:class:`LossModule`) under
  DDP, which averages the gradients over the ranks. Each rank's loss is first scaled by its share
  of the global batch's loss weight (:func:`loss_weight`: the number of sequences, or with
  DensePhysNet's ``model.object_weight != 1`` the sum of the pixel weights), so that the average
  is the gradient of the global batch's loss exactly as one process computes it
  (:meth:`Replicas.reduce`). One ``all_reduce`` of five numbers per step also gives every rank the
  global loss and flow MSE: a non-finite loss stops all ranks at the same step, and the logged
  curve is the one a single process logs.
- **normalisation**: GroupNorm (``model.norm=group``, the cpu and smoke default) needs nothing.
  BatchNorm normalises with the statistics of the batch it sees: on CUDA it is converted to
  SyncBatchNorm (statistics over the global batch, as one process has them); torch's
  SyncBatchNorm runs on GPUs only, so on the CPU each rank keeps its own batch's statistics (a
  logged note: such a run is not the one-process run).
- **who writes**: rank 0 alone collects missing datasets, holds the run folder's lock, validates,
  probes and writes checkpoints, metrics, the report and the wandb run; the others wait
  (:func:`on_main` runs a function on rank 0 and hands its error, if any, to every rank).
- **failures**: a rank that dies makes torchrun stop the others (SIGTERM, turned into
  :class:`RankStopped`); a collective that fails because a peer went away raises
  :class:`DistributedError` (:func:`collective_errors`). Checkpoints are written atomically, so
  the last one stays intact; rerunning the same command resumes from it on every rank, with
  any number of ranks.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import os
import signal
from collections.abc import Callable, Iterator
from typing import Any

import torch
from torch import nn

from densephys import keys
from densephys.config import ConfigError

__all__ = ["Ranks", "DistributedError", "RankStopped", "TIMEOUT", "ranks_from_environment", "process_group",
           "per_rank_batch", "shard", "loss_weight", "LossModule", "Replicas", "on_main", "collective_errors",
           "barrier"]

TIMEOUT = datetime.timedelta(hours=12)
"""How long a rank waits in a collective. Long, because the others wait while rank 0 collects a
missing dataset, validates or probes; a rank that dies is caught at once (torchrun stops the rest)."""


class DistributedError(RuntimeError):
    """Training over several processes failed: a rank died or the process group broke."""


class RankStopped(DistributedError):
    """This rank was stopped by a signal (torchrun stops every rank when one fails)."""


@dataclasses.dataclass(frozen=True)
class Ranks:
    """Where this process stands among the job's processes (one process: the defaults)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    backend: str | None = None

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        """Rank 0: the one that writes the run folder."""
        return self.rank == 0

    def describe(self) -> str:
        return f"rank {self.rank} of {self.world_size}" if self.distributed else "single process"


def _env_int(env: dict, name: str, default: int) -> int:
    raw = env.get(name)
    if raw is None or raw == "":
        return default
    try:
        return int(raw)
    except ValueError:
        raise ConfigError(f"environment variable {name}={raw!r}: expected an integer (torchrun sets it)") from None


def ranks_from_environment(env: dict | None = None) -> Ranks:
    """This process's rank, world size and local rank from torchrun's variables (none: one process)."""
    env = os.environ if env is None else env
    world = _env_int(env, "WORLD_SIZE", 1)
    rank, local = _env_int(env, "RANK", 0), _env_int(env, "LOCAL_RANK", 0)
    if world < 1 or not 0 <= rank < world or local < 0:
        raise ConfigError(f"torchrun's environment is inconsistent: WORLD_SIZE={world}, RANK={rank}, "
                          f"LOCAL_RANK={local}; expected WORLD_SIZE >= 1, 0 <= RANK < WORLD_SIZE, LOCAL_RANK >= 0")
    return Ranks(rank=rank, world_size=world, local_rank=local)


def _rank_device(ranks: Ranks, device: torch.device) -> torch.device:
    """The device of this rank: ``cuda:LOCAL_RANK`` on CUDA, the CPU as it is."""
    if device.type != "cuda":
        return device
    count = torch.cuda.device_count()
    if ranks.local_rank >= count:
        raise ConfigError(f"LOCAL_RANK={ranks.local_rank} but this machine has {count} CUDA device(s): expected "
                          f"torchrun --nproc_per_node <= {count} with train.device=cuda (or auto)")
    return torch.device("cuda", ranks.local_rank)


@contextlib.contextmanager
def process_group(device: torch.device | None, env: dict | None = None) -> Iterator[tuple[Ranks, torch.device]]:
    """Join torchrun's process group for the block (gloo on the CPU, nccl on CUDA); yields this
    process's :class:`Ranks` and device (``device`` must be given then). One process (no
    torchrun, or ``--nproc_per_node=1``): yields ``Ranks()`` and ``device`` and does nothing else. SIGTERM (torchrun stopping the ranks
    after one failed) raises :class:`RankStopped` while the block runs."""
    import torch.distributed as dist

    ranks = ranks_from_environment(env)
    if not ranks.distributed:
        yield ranks, device
        return
    if device is None:
        raise ValueError("process_group: several ranks need the device, to choose the backend")
    device = _rank_device(ranks, device)
    backend = "nccl" if device.type == "cuda" else "gloo"
    if device.type == "cuda":
        torch.cuda.set_device(device)
    ranks = dataclasses.replace(ranks, backend=backend)
    dist.init_process_group(backend, timeout=TIMEOUT, **({"device_id": device} if backend == "nccl" else {}))

    def stopped(signum, frame):
        signal.signal(signal.SIGTERM, signal.SIG_IGN)  # once: the report of the stop is written in peace
        raise RankStopped(f"{ranks.describe()} was stopped by {signal.Signals(signum).name} (torchrun stops every "
                          "rank when one fails: its summary above names the rank that failed first)")

    previous = signal.signal(signal.SIGTERM, stopped)
    try:
        yield ranks, device
        signal.signal(signal.SIGTERM, previous)  # after a failure SIGTERM stays ignored: the error gets printed
    finally:
        with contextlib.suppress(Exception):  # a broken group may not close cleanly
            dist.destroy_process_group()


def per_rank_batch(batch_size: int, world_size: int) -> int:
    """``train.batch_size / world_size``, refusing a world size that does not divide it."""
    if batch_size % world_size:
        raise ConfigError(f"train.batch_size={batch_size} does not divide over the {world_size} processes of this "
                          f"torchrun (world size {world_size}): expected a multiple of {world_size} (each rank "
                          f"trains train.batch_size / world size sequences per step)")
    return batch_size // world_size


def shard(idx: torch.Tensor, ranks: Ranks) -> tuple[torch.Tensor, bool]:
    """This rank's slice of a global batch of sequence indices ``idx`` ``[B]``: contiguous parts, as
    even as they go (``B / N`` each when ``N`` divides ``B``). Returns ``(indices, real)``; a rank
    whose part is empty (a last batch shorter than the world size) gets the batch's first sequence
    as a stand-in with ``real=False``: it runs the step (DDP needs every rank) and weighs nothing."""
    if not ranks.distributed:
        return idx, True
    part = torch.tensor_split(idx, ranks.world_size)[ranks.rank]
    if part.numel() == 0:
        return idx[:1], False
    return part, True


def loss_weight(model: nn.Module, batch) -> float:
    """The weight of ``batch`` in a mean loss over several batches: what ``model.training_loss``
    divides by, up to a constant. A model may say it (``model.loss_weight(batch)``: DensePhysNet's
    is its pixel weights' sum with ``object_weight != 1``); any other loss is taken to be a mean
    over whole sequences (the baselines' means over their masked steps are approximated so)."""
    if hasattr(model, "loss_weight"):
        return float(model.loss_weight(batch))
    return float(batch.batch_size[0])


class LossModule(nn.Module):
    """``forward(td) = model.training_loss(td)``: the loss as a module call, so that DDP sees the
    forward it hooks the gradients of."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model

    def forward(self, td):
        return self.model.training_loss(td)


def _has_batch_norm(model: nn.Module) -> bool:
    return any(isinstance(m, nn.modules.batchnorm._BatchNorm) for m in model.modules())


class Replicas:
    """The model under DDP on one rank: :meth:`training_loss` then :meth:`reduce` replace
    ``model.training_loss`` in a training step (module docs: the gradient averaging).

    Args:
        model: the model, on ``device``; its parameters are the ones the optimizer holds (with
            BatchNorm on CUDA its BatchNorm layers are swapped for SyncBatchNorm in place, keeping
            the same parameters and buffers, so the state dict and checkpoints are unchanged).
        ranks: this process's place (:func:`process_group`); the group must be joined.
        device: this rank's device.
    """

    def __init__(self, model: nn.Module, ranks: Ranks, device: torch.device):
        from torch.nn.parallel import DistributedDataParallel

        self.model, self.ranks, self.device = model, ranks, device
        self.note = None
        if _has_batch_norm(model):
            if device.type == "cuda":
                converted = nn.SyncBatchNorm.convert_sync_batchnorm(model)
                assert converted is model  # the top module is no BatchNorm: converted in place
                self.note = "BatchNorm -> SyncBatchNorm (statistics over the global batch)"
            else:
                self.note = ("BatchNorm on the CPU: each rank normalises with its own batch's statistics (torch's "
                             "SyncBatchNorm needs a GPU), so this run is not the one-process run; model.norm=group is")
        # DensePhysNet uses every parameter in every step (checked for every memory and input
        # option); a baseline's heads may get no gradient on a rank's batch (the inverse model's
        # masked heads), which DDP must then look for
        from densephys.models import DensePhysNet

        self.module = DistributedDataParallel(LossModule(model), device_ids=[device.index] if device.type == "cuda"
                                              else None, find_unused_parameters=not isinstance(model, DensePhysNet))

    def training_loss(self, batch) -> tuple[torch.Tensor, dict]:
        """This rank's loss and statistics on its part of the batch (through DDP)."""
        return self.module(batch)

    def reduce(self, loss: torch.Tensor, stats: dict, batch, real: bool) -> tuple[torch.Tensor, float, dict]:
        """One ``all_reduce``: returns the loss to backpropagate (this rank's, scaled by its share of the
        global loss weight times the world size, so that DDP's average is the global loss's gradient),
        the global loss value and the statistics with the global ``loss``, ``mse`` and ``zero_mse``
        (the flow MSE of zero flow on the same sequences)."""
        import torch.distributed as dist

        w = loss_weight(self.model, batch) if real else 0.0
        n = float(batch.batch_size[0]) if real else 0.0
        mse = float(stats["mse"]) if "mse" in stats else 0.0
        zero = float(batch.get(keys.NEXT_FLOW).float().square().mean()) if "mse" in stats else 0.0
        local = torch.tensor([w, w * float(loss.detach()), n, n * mse, n * zero], dtype=torch.float64,
                             device=self.device)
        dist.all_reduce(local)
        total_w, wloss, total_n, nmse, nzero = local.tolist()
        share = self.ranks.world_size * w / total_w
        out = dict(stats, loss=wloss / total_w)
        if "mse" in stats:
            out.update(mse=nmse / total_n, zero_mse=nzero / total_n)
        return loss * share, wloss / total_w, out


def on_main(ranks: Ranks, fn: Callable[..., Any], *args, share: bool = False, **kwargs) -> Any:
    """``fn(*args, **kwargs)`` on rank 0 only; every rank returns once rank 0 is done, with its
    result where ``share`` (it must pickle), else None on the others; if it raised, every rank
    raises the same type of error with its message."""
    if not ranks.distributed:
        return fn(*args, **kwargs)
    import torch.distributed as dist

    result, error = None, None
    if ranks.is_main:
        try:
            result = fn(*args, **kwargs)
        except Exception as e:  # noqa: BLE001 - handed to every rank, then raised
            error = e
    box = [(result if share else None, None if error is None else (type(error), str(error)))]
    dist.broadcast_object_list(box, src=0)
    if error is not None:
        raise error
    shared, failed = box[0]
    if failed is not None:
        cls, message = failed
        try:
            raised = cls(f"(from rank 0) {message}")
        except Exception:  # noqa: BLE001 - an error type that takes other arguments
            raised = DistributedError(f"rank 0 failed: {cls.__name__}: {message}")
        raise raised
    return result if ranks.is_main else shared


def barrier(ranks: Ranks) -> None:
    """Wait for every rank (no-op for one process)."""
    if ranks.distributed:
        import torch.distributed as dist

        dist.barrier()


def _is_collective_failure(e: BaseException) -> bool:
    import torch.distributed as dist

    text = str(e)
    return isinstance(e, getattr(dist, "DistError", ())) or "gloo" in text or "NCCL" in text


@contextlib.contextmanager
def collective_errors(ranks: Ranks, checkpoint_state: Callable[[], str]) -> Iterator[None]:
    """Turn a collective that failed (a peer rank died or hung) and :class:`RankStopped` into a
    :class:`DistributedError` naming this rank, what happened and the state of the last checkpoint
    (``checkpoint_state()``: a sentence)."""
    try:
        yield
    except RankStopped as e:
        raise RankStopped(f"{e}. {checkpoint_state()} Rerun the same command to resume.") from None
    except RuntimeError as e:
        if not (ranks.distributed and _is_collective_failure(e)):
            raise
        # torchrun's SIGTERM follows a peer's death closely: let it not cut this report short
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        first = str(e).splitlines()[0][:300]
        raise DistributedError(f"{ranks.describe()}: a collective operation failed, so another rank has died or "
                               f"hung ({first}). {checkpoint_state()} Rerun the same command to resume.") from None
