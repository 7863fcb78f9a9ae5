"""Pieces shared by the main job and later evaluations: sequences in RAM, flow metrics,
representation extraction and the property-decoding probe.

- :func:`load_sequences`: a collected dataset (:func:`densephys.data.load_dataset`) as float32
  tensors in RAM (:class:`Sequences`), the fields a model and the probes need.
- :func:`evaluate_flow`: endpoint error (EPE) of the predicted flow on object pixels
  (segmentation > 0 at t), beside the zero-flow baseline's.
- :func:`extract_representations`: roll a model over sequences in eval mode (no flow
  supervision: only depth, action and ``is_init`` are read) and return bounding-box features
  (:func:`densephys.probes.bbox_features`) of ``R_p`` and ``R_v`` at every step, with the
  labels and the flow metrics of the same pass.
- :func:`probe_properties`: 30-way linear decoders of friction and mass (D_err) on those
  features, at the last step and per step.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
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
        mass_bin, friction_bin: ``[N, S]`` int64 labels per object slot (-1 where absent).
        index: ``[N]`` int64 sequence indices in the source dataset.
    """

    depth: torch.Tensor
    action: torch.Tensor
    is_init: torch.Tensor
    flow: torch.Tensor
    segmentation: torch.Tensor
    mass_bin: torch.Tensor
    friction_bin: torch.Tensor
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
        """The ``[B, T]`` tensordict a model reads (depth, action vector, is_init) for ``idx``."""
        d = self.depth[idx]
        return TensorDict(
            {
                keys.DEPTH: d,
                keys.ACTION_VECTOR: self.action[idx],
                keys.IS_INIT: self.is_init[idx],
            },
            batch_size=d.shape[:2],
        ).to(device)

    def nbytes(self) -> int:
        return sum(getattr(self, f.name).nbytes for f in dataclasses.fields(self))


def load_sequences(path: str | Path, max_sequences: int | None = None, start: int = 0) -> Sequences:
    """Load sequences ``start .. start + max_sequences`` of a dataset into RAM (float32).

    Args:
        path: dataset folder (see :mod:`densephys.data.collect`).
        max_sequences: how many (default: all from ``start``).
        start: first sequence.
    """
    from densephys.data import load_dataset

    td = load_dataset(path)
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
        flow=td.get((keys.NEXT, keys.FLOW)).to(torch.float32).contiguous(),
        segmentation=td.get(keys.SEGMENTATION).to(torch.uint8).contiguous(),
        # properties are constant within a sequence: read them at step 0
        mass_bin=phys.get(keys.MASS_BIN)[:, 0].to(torch.int64).clone(),
        friction_bin=phys.get(keys.FRICTION_BIN)[:, 0].to(torch.int64).clone(),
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
                  desc: str = "validate") -> dict[str, Any]:
    """EPE of ``model`` (eval mode, sequence mode) on object pixels of ``data``, vs zero flow."""
    out = extract_representations(model, data, batch_size=batch_size, features=False,
                                  progress=progress, desc=desc)
    return out["flow"]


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

    Only depth, action vector and ``is_init`` are given to the model (no flow supervision);
    the ground-truth flow is used only to score the predictions.

    Args:
        model: a DensePhysNet-like tensordict module with ``set_recurrent_mode`` writing
            ``keys.R_P``, ``keys.R_V`` and ``keys.PRED_FLOW``.
        data: the sequences.
        batch_size: sequences per forward pass.
        pool: bounding-box features are ``C x pool x pool`` (see :func:`bbox_features`).
        slot: the object slot whose bounding box (segmentation == slot + 1 at each step) is used.
        features: compute the bounding-box features (else only the flow metrics).
        progress: show a progress bar.
        desc: the progress bar's label.
        keep_predictions: also return the predicted flow of the first this many sequences.

    Returns:
        ``{"R_p": [N, T, D] float32 numpy, "R_v": [N, T, D], "mass_bin": [N], "friction_bin":
        [N] (slot ``slot``), "flow": FlowStats.result() dict, "pred_flow": [k, T, 2, H, W]
        tensor (if keep_predictions)}``.
    """
    was_training = model.training
    model.eval()
    device = _model_device(model)
    stats = FlowStats.zeros(data.steps)
    rp_all, rv_all, kept = [], [], []
    n = len(data)
    bar = tqdm(total=n, desc=desc, unit="seq", disable=not progress, dynamic_ncols=True, leave=False)
    try:
        for idx in iterate_batches(n, batch_size, shuffle=False):
            td = data.model_input(idx, device)
            with model.set_recurrent_mode(True):
                td = model(td)
            pred = td.get(keys.PRED_FLOW)
            stats.add(pred, data.flow[idx], data.segmentation[idx])
            if keep_predictions and sum(len(k) for k in kept) < keep_predictions:
                kept.append(pred[: keep_predictions - sum(len(k) for k in kept)].float().cpu())
            if features:
                b, t = td.batch_size
                seg = data.segmentation[idx].reshape(b * t, *data.resolution)
                for key, sink in ((keys.R_P, rp_all), (keys.R_V, rv_all)):
                    rep = td.get(key).reshape(b * t, *td.get(key).shape[2:]).float().cpu()
                    f = bbox_features(rep, seg, slot=slot, pool=pool, on_empty="full")
                    sink.append(f.reshape(b, t, -1))
            bar.update(len(idx))
    finally:
        bar.close()
        model.train(was_training)
    out: dict[str, Any] = {
        "flow": stats.result(),
        "mass_bin": data.mass_bin[:, slot].numpy(),
        "friction_bin": data.friction_bin[:, slot].numpy(),
    }
    if features:
        out["R_p"] = np.concatenate(rp_all, 0)
        out["R_v"] = np.concatenate(rv_all, 0)
    if keep_predictions:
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
    """30-way linear decoders of the friction and mass bins on bounding-box features.

    Args:
        train_reps / test_reps: outputs of :func:`extract_representations` (the decoders are fit
            on ``train_reps`` and scored on ``test_reps``).
        num_bins, C, max_iter: see :func:`densephys.probes.decode_properties`.
        per_step: also decode at every step ``0..T-1`` (one decoder per step).
        per_step_reps: which representations to decode per step.

    Returns:
        ``{"last_step": {"R_p": {"friction": {"d_err", "accuracy", "middle"}, "mass": {...}},
        "R_v": {...}}, "per_step": {"R_p": {"friction": [T], "mass": [T]}, ...},
        "random": 9.989, "middle": 7.5, "num_train": int, "num_test": int}``.
    """
    for name, reps in (("train_reps", train_reps), ("test_reps", test_reps)):
        for rep in ("R_p", "R_v"):
            if rep not in reps:
                raise ValueError(f"{name} has no {rep!r} features (extract with features=True)")
    steps = train_reps["R_p"].shape[1]

    def decode(rep: str, t: int) -> dict[str, Any]:
        return decode_properties(
            train_reps[rep][:, t], train_reps["mass_bin"], train_reps["friction_bin"],
            test_reps[rep][:, t], test_reps["mass_bin"], test_reps["friction_bin"],
            num_bins=num_bins, C=C, max_iter=max_iter,
        )

    out: dict[str, Any] = {"last_step": {}, "per_step": {}}
    base = None
    for rep in ("R_p", "R_v"):
        res = decode(rep, steps - 1)
        base = res
        out["last_step"][rep] = {"friction": res["friction"], "mass": res["mass"]}
    out["random"] = base["random"]
    out["middle"] = base["middle"]
    if per_step:
        for rep in per_step_reps:
            curves: dict[str, list[float]] = {"friction": [], "mass": []}
            for t in range(steps):
                res = out["last_step"][rep] if t == steps - 1 else decode(rep, t)
                for prop in curves:
                    curves[prop].append(float(res[prop]["d_err"]))
            out["per_step"][rep] = curves
    out["num_train"] = int(train_reps["R_p"].shape[0])
    out["num_test"] = int(test_reps["R_p"].shape[0])
    return out
