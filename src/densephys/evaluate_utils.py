"""Pieces shared by the main job and later evaluations: sequences in RAM, flow metrics,
representation extraction and the property-decoding probe.

- :func:`load_sequences`: a collected dataset (:func:`densephys.data.load_dataset`) as float32
  tensors in RAM (:class:`Sequences`), the fields a model and the probes need.
- :func:`evaluate_flow`: endpoint error (EPE) of the predicted flow on object pixels
  (segmentation > 0 at t), beside the zero-flow baseline's.
- :func:`evaluate_loss`: a model's mean training loss on sequences (eval mode, no gradients).
- :func:`extract_representations`: roll a model over sequences in eval mode (no flow
  supervision: :meth:`Sequences.model_input` has no flow) and return features of whichever of
  ``R_p`` and ``R_v`` it writes at every step (bounding-box features,
  :func:`densephys.probes.bbox_features`, of feature maps; vectors as they are), with the
  labels and, for models that predict flow, the flow metrics of the same pass.
- :func:`probe_properties`: 30-way linear decoders of friction and mass (D_err) on those
  features, at the last step and per step.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

from densephys import keys
from densephys.probes import bbox_features, decode_properties

__all__ = [
    "Sequences",
    "load_sequences",
    "iterate_batches",
    "FlowStats",
    "evaluate_flow",
    "evaluate_loss",
    "extract_representations",
    "probe_properties",
]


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

    def __len__(self) -> int:
        return int(self.depth.shape[0])

    @property
    def steps(self) -> int:
        return int(self.depth.shape[1])

    @property
    def resolution(self) -> tuple[int, int]:
        return int(self.depth.shape[-2]), int(self.depth.shape[-1])

    def select(self, idx: torch.Tensor | slice) -> "Sequences":
        return Sequences(**{f.name: getattr(self, f.name)[idx] for f in dataclasses.fields(self)})

    def model_input(self, idx: torch.Tensor | slice, device: torch.device | str = "cpu") -> TensorDict:
        """The ``[B, T]`` tensordict any model reads for sequences ``idx``, never the flow.

        Keys: ``keys.DEPTH``, ``keys.ACTION_VECTOR``, ``keys.IS_INIT``, ``keys.SEGMENTATION``,
        ``("next", keys.DEPTH)`` and ``("next", keys.SEGMENTATION)``.
        """
        d = self.depth[idx]
        return TensorDict(
            {
                keys.DEPTH: d,
                keys.ACTION_VECTOR: self.action[idx],
                keys.IS_INIT: self.is_init[idx],
                keys.SEGMENTATION: self.segmentation[idx],
                keys.NEXT: {keys.DEPTH: self.next_depth[idx], keys.SEGMENTATION: self.next_segmentation[idx]},
            },
            batch_size=d.shape[:2],
        ).to(device)

    def training_input(self, idx: torch.Tensor | slice, device: torch.device | str = "cpu") -> TensorDict:
        """:meth:`model_input` plus the supervision ``("next", keys.FLOW)`` (for ``training_loss``)."""
        td = self.model_input(idx, device)
        td.set(keys.NEXT_FLOW, self.flow[idx].to(td.device))
        return td

    def nbytes(self) -> int:
        return sum(getattr(self, f.name).nbytes for f in dataclasses.fields(self))


def load_sequences(path: str | Path, max_sequences: int | None = None, start: int = 0,
                   verify: bool = True) -> Sequences:
    """Load sequences ``start .. start + max_sequences`` of a dataset into RAM (float32).

    Args:
        path: dataset folder (see :mod:`densephys.data.collect`).
        max_sequences: how many (default: all from ``start``).
        start: first sequence.
        verify: refuse a dataset whose checksums do not match (:func:`densephys.data.verify_dataset`).
    """
    from densephys.data import load_dataset

    td = load_dataset(path, verify=verify)
    n = td.shape[0]
    stop = n if max_sequences is None else min(n, start + int(max_sequences))
    if not 0 <= start < stop:
        raise ValueError(f"no sequences to load from {path}: start={start}, stop={stop}, dataset has {n}")
    td = td[start:stop]
    phys = td.get(keys.PHYSICS)
    return Sequences(
        depth=td.get(keys.DEPTH).to(torch.float32).contiguous(),
        action=td.get(keys.ACTION_VECTOR).to(torch.float32).contiguous(),
        is_init=td.get(keys.IS_INIT).to(torch.bool).contiguous(),
        flow=td.get(keys.NEXT_FLOW).to(torch.float32).contiguous(),
        segmentation=td.get(keys.SEGMENTATION).to(torch.uint8).contiguous(),
        next_depth=td.get(keys.NEXT_DEPTH).to(torch.float32).contiguous(),
        next_segmentation=td.get(keys.NEXT_SEGMENTATION).to(torch.uint8).contiguous(),
        # properties are constant within a sequence: read them at step 0
        mass_bin=phys.get(keys.MASS_BIN)[:, 0].to(torch.int64).clone(),
        friction_bin=phys.get(keys.FRICTION_BIN)[:, 0].to(torch.int64).clone(),
        material=phys.get(keys.MATERIAL)[:, 0].to(torch.int64).clone(),
        index=torch.arange(start, stop, dtype=torch.int64),
    )


def iterate_batches(n: int, batch_size: int, generator: torch.Generator | None = None,
                    shuffle: bool = True, drop_last: bool = False) -> Iterator[torch.Tensor]:
    """Index batches over ``range(n)`` (shuffled with ``generator`` when ``shuffle``)."""
    order = torch.randperm(n, generator=generator) if shuffle else torch.arange(n)
    stop = n - n % batch_size if (drop_last and n >= batch_size) else n
    for i in range(0, stop, batch_size):
        yield order[i : i + batch_size]


@dataclasses.dataclass
class FlowStats:
    """Sums of flow endpoint errors on object pixels, per step (``[T]`` float64 tensors)."""

    epe_sum: torch.Tensor
    zero_sum: torch.Tensor
    count: torch.Tensor
    sq_err_sum: float = 0.0
    num_values: int = 0

    @classmethod
    def zeros(cls, steps: int) -> "FlowStats":
        z = torch.zeros(steps, dtype=torch.float64)
        return cls(z.clone(), z.clone(), z.clone())

    def add(self, pred: torch.Tensor, gt: torch.Tensor, seg: torch.Tensor) -> None:
        """``pred``/``gt`` ``[B, T, 2, H, W]``, ``seg`` ``[B, T, H, W]``."""
        pred = pred.detach().float().cpu()
        gt = gt.float().cpu()
        mask = (seg > 0).to(torch.float64)
        err = (pred - gt).square().sum(2).sqrt().double()  # [B, T, H, W]
        zero = gt.square().sum(2).sqrt().double()
        self.epe_sum += (err * mask).sum((0, 2, 3))
        self.zero_sum += (zero * mask).sum((0, 2, 3))
        self.count += mask.sum((0, 2, 3))
        self.sq_err_sum += float((pred - gt).double().square().sum())
        self.num_values += pred.numel()

    def result(self) -> dict[str, Any]:
        c = self.count.clamp_min(1)
        total = float(self.count.sum().clamp_min(1))
        epe = float(self.epe_sum.sum()) / total
        zero = float(self.zero_sum.sum()) / total
        return {
            "epe": epe,
            "zero_flow_epe": zero,
            "epe_ratio": epe / max(zero, 1e-12),
            "mse": self.sq_err_sum / max(self.num_values, 1),
            "epe_per_step": (self.epe_sum / c).tolist(),
            "zero_flow_epe_per_step": (self.zero_sum / c).tolist(),
            "object_pixels": int(self.count.sum()),
        }


def _model_device(model: torch.nn.Module) -> torch.device:
    return next(model.parameters()).device


@torch.no_grad()
def evaluate_flow(model, data: Sequences, batch_size: int = 32, progress: bool = False,
                  desc: str = "validate") -> dict[str, Any] | None:
    """EPE of ``model`` (eval mode, sequence mode) on object pixels of ``data``, vs zero flow.

    None for a model that writes no ``keys.PRED_FLOW``.
    """
    out = extract_representations(model, data, batch_size=batch_size, features=False,
                                  progress=progress, desc=desc)
    return out["flow"]


@torch.no_grad()
def evaluate_loss(model, data: Sequences, batch_size: int = 32, progress: bool = False,
                  desc: str = "validate") -> float:
    """Mean ``model.training_loss`` over ``data`` (per sequence), in eval mode without gradients.

    Batches of :meth:`Sequences.training_input` in order; each batch's loss is weighted by its
    number of sequences. The model's train/eval mode is restored afterwards.
    """
    was_training = model.training
    model.eval()
    device = _model_device(model)
    total, n = 0.0, len(data)
    bar = tqdm(total=n, desc=desc, unit="seq", disable=not progress, dynamic_ncols=True, leave=False)
    try:
        for idx in iterate_batches(n, batch_size, shuffle=False):
            loss, _ = model.training_loss(data.training_input(idx, device))
            total += float(loss) * len(idx)
            bar.update(len(idx))
    finally:
        bar.close()
        model.train(was_training)
    return total / max(n, 1)


REPS = {"R_p": keys.R_P, "R_v": keys.R_V}
"""Representation names (as in the probe results) and the tensordict keys they are read from."""


def _features(rep: torch.Tensor, seg: torch.Tensor, name: str, slot: int, pool: int) -> tuple[torch.Tensor, str]:
    """``[B, T, D]`` features of a ``[B, T, C, h, w]`` map (bounding box) or ``[B, T, D]`` vector."""
    b, t = rep.shape[:2]
    rep = rep.detach().float().cpu()
    if rep.ndim == 5:
        f = bbox_features(rep.reshape(b * t, *rep.shape[2:]), seg.reshape(b * t, *seg.shape[2:]),
                          slot=slot, pool=pool, on_empty="full")
        return torch.as_tensor(f).reshape(b, t, -1), "bbox"
    if rep.ndim == 3:
        return rep, "vector"
    raise ValueError(f"{name} must be a [B, T, C, h, w] map or a [B, T, D] vector, got shape {tuple(rep.shape)}")


@torch.no_grad()
def extract_representations(
    model,
    data: Sequences,
    batch_size: int = 32,
    pool: int = 4,
    slot: int = 0,
    features: bool = True,
    progress: bool = False,
    desc: str = "extract",
    keep_predictions: int = 0,
) -> dict[str, Any]:
    """Roll ``model`` over whole sequences in eval mode and take its representations.

    The model gets :meth:`Sequences.model_input` (no flow supervision); the ground-truth flow
    is used only to score the predicted flow of models that write one.

    Args:
        model: a tensordict module with ``set_recurrent_mode`` writing ``keys.R_P`` and
            optionally ``keys.R_V`` (``[B, T, C, h, w]`` maps or ``[B, T, D]`` vectors) and
            ``keys.PRED_FLOW`` (see :mod:`densephys.models.registry`).
        data: the sequences.
        batch_size: sequences per forward pass.
        pool: bounding-box features of a map are ``C x pool x pool`` (see :func:`bbox_features`).
        slot: the object slot whose bounding box (segmentation == slot + 1 at each step) is used.
        features: compute the representation features (else only the flow metrics and labels).
        progress: show a progress bar.
        desc: the progress bar's label.
        keep_predictions: also return the predicted flow of the first this many sequences
            (models that predict flow).

    Returns:
        ``{"R_p": [N, T, D] float32 numpy, "R_v": [N, T, D] (each only if the model writes it),
        "feature_kind": {"R_p": "bbox" | "vector", ...}, "mass_bin": [N], "friction_bin": [N],
        "material": [N] (slot ``slot``), "flow": FlowStats.result() dict or None (no
        ``keys.PRED_FLOW``), "pred_flow": [k, T, 2, H, W] tensor (if keep_predictions and the
        model predicts flow)}``.
    """
    was_training = model.training
    model.eval()
    device = _model_device(model)
    stats = FlowStats.zeros(data.steps)
    has_flow = False
    reps: dict[str, list[torch.Tensor]] = {}
    kinds: dict[str, str] = {}
    kept: list[torch.Tensor] = []
    n = len(data)
    bar = tqdm(total=n, desc=desc, unit="seq", disable=not progress, dynamic_ncols=True, leave=False)
    try:
        for idx in iterate_batches(n, batch_size, shuffle=False):
            td = data.model_input(idx, device)
            with model.set_recurrent_mode(True):
                td = model(td)
            names = set(td.keys(include_nested=True))
            if keys.PRED_FLOW in names:
                has_flow = True
                pred = td.get(keys.PRED_FLOW)
                stats.add(pred, data.flow[idx], data.segmentation[idx])
                if keep_predictions and sum(len(k) for k in kept) < keep_predictions:
                    kept.append(pred[: keep_predictions - sum(len(k) for k in kept)].float().cpu())
            if features:
                for name, key in REPS.items():
                    if key in names:
                        f, kinds[name] = _features(td.get(key), data.segmentation[idx], name, slot, pool)
                        reps.setdefault(name, []).append(f)
            bar.update(len(idx))
    finally:
        bar.close()
        model.train(was_training)
    out: dict[str, Any] = {
        "flow": stats.result() if has_flow else None,
        "mass_bin": data.mass_bin[:, slot].numpy(),
        "friction_bin": data.friction_bin[:, slot].numpy(),
        "material": data.material[:, slot].numpy(),
    }
    if features:
        for name, chunks in reps.items():
            out[name] = torch.cat(chunks, 0).numpy()
        out["feature_kind"] = kinds
    if keep_predictions and has_flow:
        out["pred_flow"] = torch.cat(kept, 0)
    return out


def probe_properties(
    train_reps: dict[str, Any],
    test_reps: dict[str, Any],
    num_bins: int = 30,
    C: float = 1.0,
    max_iter: int = 2000,
    per_step: bool = True,
    per_step_reps: tuple[str, ...] = ("R_p", "R_v"),
) -> dict[str, Any]:
    """30-way linear decoders of the friction and mass bins on representation features.

    Every representation present in both ``train_reps`` and ``test_reps`` is decoded: ``R_p``
    is required, ``R_v`` optional (a model without it, e.g. Push-Net, has none).

    Args:
        train_reps / test_reps: outputs of :func:`extract_representations` (the decoders are fit
            on ``train_reps`` and scored on ``test_reps``).
        num_bins, C, max_iter: see :func:`densephys.probes.decode_properties`.
        per_step: also decode at every step ``0..T-1`` (one decoder per step).
        per_step_reps: which representations to decode per step (those not present are skipped).

    Returns:
        ``{"last_step": {"R_p": {"friction": {"d_err", "accuracy", "middle"}, "mass": {...}},
        "R_v": {...} (if present)}, "per_step": {"R_p": {"friction": [T], "mass": [T]}, ...},
        "random": 9.989, "middle": 7.5, "num_train": int, "num_test": int}``.
    """
    for name, reps in (("train_reps", train_reps), ("test_reps", test_reps)):
        if "R_p" not in reps:
            raise ValueError(f"{name} has no 'R_p' features (the model must write keys.R_P; "
                             "extract with features=True)")
    present = [r for r in REPS if r in train_reps and r in test_reps]
    for r in REPS:
        if (r in train_reps) != (r in test_reps):
            raise ValueError(f"{r!r} features are in only one of train_reps and test_reps")
    steps = train_reps["R_p"].shape[1]

    def decode(rep: str, t: int) -> dict[str, Any]:
        return decode_properties(
            train_reps[rep][:, t], train_reps["mass_bin"], train_reps["friction_bin"],
            test_reps[rep][:, t], test_reps["mass_bin"], test_reps["friction_bin"],
            num_bins=num_bins, C=C, max_iter=max_iter,
        )

    out: dict[str, Any] = {"last_step": {}, "per_step": {}}
    base = None
    for rep in present:
        res = decode(rep, steps - 1)
        base = base or res
        out["last_step"][rep] = {"friction": res["friction"], "mass": res["mass"]}
    out["random"] = base["random"]
    out["middle"] = base["middle"]
    if per_step:
        for rep in (r for r in per_step_reps if r in present):
            curves: dict[str, list[float]] = {"friction": [], "mass": []}
            for t in range(steps):
                res = out["last_step"][rep] if t == steps - 1 else decode(rep, t)
                for prop in curves:
                    curves[prop].append(float(res[prop]["d_err"]))
            out["per_step"][rep] = curves
    out["num_train"] = int(train_reps["R_p"].shape[0])
    out["num_test"] = int(test_reps["R_p"].shape[0])
    return out
