"""Collected sequences, the way models and probes read them.

- :func:`load_sequences`: a collected dataset (:func:`densephys.data.load_dataset`, checked whole)
  as float32 tensors in RAM (:class:`Sequences`), the fields a model and the probes need; with
  ``stream=True`` the per-step fields stay on disk (memory-mapped) and each indexed batch is read
  and converted when it is taken (:class:`StreamedField`): the same values as in RAM.
- :func:`iterate_batches`: batches of sequence indices, shuffled by a generator or in order.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterator
from pathlib import Path

import torch
from tensordict import TensorDict

from densephys import keys

__all__ = ["Sequences", "StreamedField", "iterate_batches", "load_sequences", "observed_flow"]


class StreamedField:
    """A dataset field left on disk: indexing reads those entries and converts them to ``dtype``.

    Whole sequences (an int, a slice or a 1-D index tensor over the first dim) of a memory-mapped
    field are read with ``os.preadv`` into a fresh buffer, so they never become resident pages of
    a mapping (the process's RSS holds the batch, not the file); other indexing goes through the
    mapping. Supports what the pipeline does with a field: ``field[idx]``, ``.shape``, ``.nbytes``.
    """

    def __init__(self, source: torch.Tensor, dtype: torch.dtype):
        self.source, self.dtype = source, dtype
        name = getattr(source, "filename", None)
        self._file = name if (name and source.is_contiguous() and source.ndim >= 1) else None

    def _rows(self, rows: list[int]) -> torch.Tensor:
        src = self.source
        item = src.element_size()
        row = (src[0].numel() if src.shape[0] else 0) * item
        base = src.storage_offset() * item
        buf = bytearray(len(rows) * row)
        view = memoryview(buf)
        fd = os.open(self._file, os.O_RDONLY)
        try:
            for k, i in enumerate(rows):
                got = os.preadv(fd, [view[k * row:(k + 1) * row]], base + i * row)
                if got != row:
                    raise OSError(f"{self._file}: read {got} of {row} bytes of sequence {i} (truncated?)")
        finally:
            os.close(fd)
        if not buf:
            return torch.empty(0, *src.shape[1:], dtype=src.dtype)
        return torch.frombuffer(buf, dtype=src.dtype).reshape(len(rows), *src.shape[1:])

    def __getitem__(self, idx) -> torch.Tensor:
        n = self.source.shape[0]
        if self._file is not None:
            if isinstance(idx, int):
                return self._rows([range(n)[idx]])[0].to(self.dtype)
            if isinstance(idx, slice):
                return self._rows(list(range(n))[idx]).to(self.dtype)
            if isinstance(idx, torch.Tensor) and idx.dtype != torch.bool and idx.ndim == 1:
                return self._rows([range(n)[int(i)] for i in idx]).to(self.dtype)
        return self.source[idx].to(self.dtype)

    @property
    def shape(self) -> torch.Size:
        return self.source.shape

    @property
    def nbytes(self) -> int:
        return self.source.numel() * torch.empty((), dtype=self.dtype).element_size()


@dataclasses.dataclass
class Sequences:
    """``N`` whole sequences of ``T`` steps in RAM (float32 where the model reads floats).

    Attributes:
        depth: ``[N, T, 1, H, W]`` float32, metres.
        action: ``[N, T, A]`` float32 action vectors.
        is_init: ``[N, T, 1]`` bool.
        flow: ``[N, T, 2, H, W]`` float32 ground-truth flow of each step (``("next", "flow")``).
        segmentation: ``[N, T, H, W]`` uint8 at t (0 background, k for slot k-1).
        next_depth: ``[N, T, 1, H, W]`` float32, the depth after each step (``("next", "depth")``).
        next_segmentation: ``[N, T, H, W]`` uint8 after each step (``("next", "segmentation")``).
        mass_bin, friction_bin: ``[N, S]`` int64 labels per object slot (-1 where absent).
        material: ``[N, S]`` int64 material index per object slot (``physics.material`` at
            step 0; -1 where absent or not defined).
        index: ``[N]`` int64 sequence indices in the source dataset.
        what_if_action: ``[N, T, K, A]`` float32 vectors of the K what-if actions of each step,
            or None for a dataset collected without them (``env.task.what_if_actions=0``).
        what_if_flow: ``[N, T, K, 2, H, W]`` their exact flows (``("next", "what_if", "flow")``),
            left on disk (a :class:`StreamedField`: K flows per step would multiply the RAM), or None.
    """

    depth: torch.Tensor
    action: torch.Tensor
    is_init: torch.Tensor
    flow: torch.Tensor
    segmentation: torch.Tensor
    next_depth: torch.Tensor
    next_segmentation: torch.Tensor
    mass_bin: torch.Tensor
    friction_bin: torch.Tensor
    material: torch.Tensor
    index: torch.Tensor
    what_if_action: torch.Tensor | None = None
    what_if_flow: StreamedField | torch.Tensor | None = None

    def __len__(self) -> int:
        return int(self.depth.shape[0])

    @property
    def steps(self) -> int:
        return int(self.depth.shape[1])

    @property
    def resolution(self) -> tuple[int, int]:
        return int(self.depth.shape[-2]), int(self.depth.shape[-1])

    @property
    def what_if_count(self) -> int:
        """K, the what-if actions stored per step (0 without)."""
        return 0 if self.what_if_action is None else int(self.what_if_action.shape[2])

    def select(self, idx: torch.Tensor | slice) -> "Sequences":
        """The sequences ``idx`` (a streamed what-if flow stays on disk)."""
        def pick(x):
            if x is None:
                return None
            if x is self.what_if_flow and isinstance(x, StreamedField):
                return StreamedField(x.source[idx], x.dtype)
            return x[idx]

        return Sequences(**{f.name: pick(getattr(self, f.name)) for f in dataclasses.fields(self)})

    def model_input(self, idx: torch.Tensor | slice, device: torch.device | str = "cpu") -> TensorDict:
        """The ``[B, T]`` tensordict any model reads for sequences ``idx``, never the flow to predict.

        Keys: ``keys.DEPTH``, ``keys.ACTION_VECTOR``, ``keys.IS_INIT``, ``keys.SEGMENTATION``,
        ``keys.FLOW`` (the observed motion of the *previous* interaction, as the env's root
        observation holds it: :func:`observed_flow`), ``("next", keys.DEPTH)`` and
        ``("next", keys.SEGMENTATION)``.
        """
        return _to_device(self._cpu_input(idx)[0], device)

    def training_input(self, idx: torch.Tensor | slice, device: torch.device | str = "cpu",
                       what_if: int = 0, labels: bool = False) -> TensorDict:
        """:meth:`model_input` plus the supervision ``("next", keys.FLOW)`` (for ``training_loss``);
        with ``what_if = k > 0`` also the first k what-if actions of each step,
        ``keys.WHAT_IF_ACTION_VECTOR`` ``[B, T, k, A]``, and their flows, ``keys.NEXT_WHAT_IF_FLOW``;
        with ``labels`` the property labels ``(keys.PHYSICS, keys.FRICTION_BIN)`` and
        ``(keys.PHYSICS, keys.MASS_BIN)`` ``[B, T, S]`` (the same at every step; -1 for an empty
        slot), for a model trained on them (the supervised upper bound; no self-supervised model
        reads them)."""
        if not 0 <= what_if <= self.what_if_count:
            raise ValueError(f"what_if={what_if}: these sequences hold {self.what_if_count} what-if action(s) per "
                             "step; expected 0..that (collect with env.task.what_if_actions >= what_if)")
        td, flow = self._cpu_input(idx)
        td.set(keys.NEXT_FLOW, flow)
        if what_if:
            td.set(keys.WHAT_IF_ACTION_VECTOR, self.what_if_action[idx][:, :, :what_if])
            td.set(keys.NEXT_WHAT_IF_FLOW, self.what_if_flow[idx][:, :, :what_if])
        if labels:
            t = self.steps
            for key, value in ((keys.FRICTION_BIN, self.friction_bin[idx]), (keys.MASS_BIN, self.mass_bin[idx])):
                td.set((keys.PHYSICS, key), value.unsqueeze(1).expand(-1, t, -1).contiguous())
        return _to_device(td, device)

    def _cpu_input(self, idx) -> tuple[TensorDict, torch.Tensor]:
        d = self.depth[idx]
        is_init = self.is_init[idx]
        flow = self.flow[idx]
        td = TensorDict(
            {
                keys.DEPTH: d,
                keys.ACTION_VECTOR: self.action[idx],
                keys.IS_INIT: is_init,
                keys.SEGMENTATION: self.segmentation[idx],
                keys.FLOW: observed_flow(flow, is_init),
                keys.NEXT: {keys.DEPTH: self.next_depth[idx], keys.SEGMENTATION: self.next_segmentation[idx]},
            },
            batch_size=d.shape[:2],
        )
        return td, flow

    @classmethod
    def from_tensordict(cls, td: TensorDict, start: int = 0, stream: bool = False) -> "Sequences":
        """From ``[N, T]`` sequences as collected (a dataset's, or stacked ``env.rollout`` outputs);
        ``stream``: leave the per-step fields where they are (see :func:`load_sequences`)."""
        phys = td.get(keys.PHYSICS)
        n = td.shape[0]
        sources = {"depth": (keys.DEPTH, torch.float32), "action": (keys.ACTION_VECTOR, torch.float32),
                   "is_init": (keys.IS_INIT, torch.bool), "flow": (keys.NEXT_FLOW, torch.float32),
                   "segmentation": (keys.SEGMENTATION, torch.uint8), "next_depth": (keys.NEXT_DEPTH, torch.float32),
                   "next_segmentation": (keys.NEXT_SEGMENTATION, torch.uint8)}
        fields = {name: (StreamedField(td.get(key), dt) if stream else td.get(key).to(dt).contiguous())
                  for name, (key, dt) in sources.items()}
        if keys.NEXT_WHAT_IF_FLOW in td.keys(True, True):
            fields["what_if_action"] = td.get(keys.NEXT_WHAT_IF_ACTION_VECTOR).to(torch.float32).contiguous()
            fields["what_if_flow"] = StreamedField(td.get(keys.NEXT_WHAT_IF_FLOW), torch.float32)
        return cls(
            **fields,
            # properties are constant within a sequence: read them at step 0
            mass_bin=phys.get(keys.MASS_BIN)[:, 0].to(torch.int64).clone(),
            friction_bin=phys.get(keys.FRICTION_BIN)[:, 0].to(torch.int64).clone(),
            material=phys.get(keys.MATERIAL)[:, 0].to(torch.int64).clone(),
            index=torch.arange(start, start + n, dtype=torch.int64),
        )

    def nbytes(self) -> int:
        return sum(getattr(self, f.name).nbytes for f in dataclasses.fields(self) if getattr(self, f.name) is not None)


def observed_flow(next_flow: torch.Tensor, is_init: torch.Tensor) -> torch.Tensor:
    """The root ``keys.FLOW`` of each step, as the env observes it: the flow of the previous
    interaction (``next_flow[:, t - 1]``), zeros at a sequence start.

    Args:
        next_flow: ``[N, T, 2, H, W]`` the flow caused by each step's interaction.
        is_init: ``[N, T, 1]`` bool, True on a sequence's first observation.

    Returns:
        ``[N, T, 2, H, W]``.
    """
    out = torch.zeros_like(next_flow)
    out[:, 1:] = next_flow[:, :-1]
    return out.masked_fill(is_init.reshape(*is_init.shape[:2], 1, 1, 1).bool(), 0.0)


def _to_device(td: TensorDict, device: torch.device | str) -> TensorDict:
    """The batch on ``device``: as it is on the CPU; to a GPU from pinned memory, without blocking."""
    device = torch.device(device)
    if device.type == "cpu":
        return td
    return td.pin_memory().to(device, non_blocking=True)


def load_sequences(path: str | Path, max_sequences: int | None = None, start: int = 0,
                   verify: bool = True, stream: bool = False) -> Sequences:
    """Load sequences ``start .. start + max_sequences`` of a dataset into RAM (float32).

    Args:
        path: dataset folder (see :mod:`densephys.data.collect`).
        max_sequences: how many (default: all from ``start``).
        start: first sequence.
        verify: refuse a dataset whose checksums do not match (:func:`densephys.data.verify_dataset`).
        stream: keep the per-step fields on disk (:class:`StreamedField`): RAM then holds one batch
            at a time instead of the split in float32 (~16 GB per 1000 sequences of 9 steps at 160x160).
    """
    from densephys.data.reader import load_dataset

    td = load_dataset(path, verify=verify)
    n = td.shape[0]
    stop = n if max_sequences is None else min(n, start + int(max_sequences))
    if not 0 <= start < stop:
        raise ValueError(f"no sequences to load from {path}: start={start}, stop={stop}, dataset has {n}")
    return Sequences.from_tensordict(td[start:stop], start=start, stream=stream)


def iterate_batches(n: int, batch_size: int, generator: torch.Generator | None = None,
                    shuffle: bool = True, drop_last: bool = False) -> Iterator[torch.Tensor]:
    """Index batches over ``range(n)`` (shuffled with ``generator`` when ``shuffle``)."""
    order = torch.randperm(n, generator=generator) if shuffle else torch.arange(n)
    stop = n - n % batch_size if (drop_last and n >= batch_size) else n
    for i in range(0, stop, batch_size):
        yield order[i : i + batch_size]
