"""A trained model's pass over sequences, without flow supervision: the main job's validation
and the representations its probe reads.

- :class:`FlowStats`: endpoint error (EPE) of predicted flow on object pixels (segmentation > 0
  at t), beside the zero-flow baseline's, per step.
- :func:`evaluate_loss`: a model's mean training loss on sequences (eval mode, no gradients).
- :func:`extract_representations`: roll a model over sequences in eval mode
  (:meth:`~densephys.data.sequences.Sequences.model_input` has no flow to predict) and return features of
  whichever of ``R_p`` and ``R_v`` it writes at every step (bounding-box features,
  :func:`densephys.analysis.probes.bbox_features`, of feature maps; vectors as they are), with the labels
  and, for models that predict flow, the flow metrics of the same pass. The decoders on them are
  :func:`densephys.analysis.probes.probe_properties`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import torch
from tqdm.auto import tqdm

from densephys import keys
from densephys.analysis.probes import bbox_features
from densephys.data.sequences import Sequences, iterate_batches

__all__ = ["FlowStats", "evaluate_loss", "REPS", "extract_representations"]


@dataclasses.dataclass
class FlowStats:
    """Sums of flow endpoint errors on object pixels, per step (``[T]`` float64 tensors).

    Besides the per-pixel EPE it sums the *object motion* error: per object (segmentation label)
    and step, the distance between the mean predicted and the mean true flow over the object's
    pixels (how far off the predicted centroid motion is, in pixels), and the same for zero flow.
    """

    epe_sum: torch.Tensor
    zero_sum: torch.Tensor
    count: torch.Tensor
    sq_err_sum: float = 0.0
    num_values: int = 0
    motion_sum: torch.Tensor | None = None
    motion_zero_sum: torch.Tensor | None = None
    motion_count: torch.Tensor | None = None

    @classmethod
    def zeros(cls, steps: int) -> "FlowStats":
        z = torch.zeros(steps, dtype=torch.float64)
        return cls(z.clone(), z.clone(), z.clone(), motion_sum=z.clone(), motion_zero_sum=z.clone(),
                   motion_count=z.clone())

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
        labels = int(seg.max()) if seg.numel() else 0
        if labels > 0:
            onehot = (seg.long().unsqueeze(2) == torch.arange(1, labels + 1).view(1, 1, -1, 1, 1)).double()  # [B, T, K, H, W]
            pixels = onehot.sum((-1, -2))  # [B, T, K]
            mean = lambda f: torch.einsum("btchw,btkhw->btkc", f.double(), onehot) / pixels.clamp_min(1).unsqueeze(-1)  # noqa: E731
            mp, mg = mean(pred), mean(gt)  # [B, T, K, 2]
            present = (pixels > 0).double()
            self.motion_sum += ((mp - mg).norm(dim=-1) * present).sum((0, 2))
            self.motion_zero_sum += (mg.norm(dim=-1) * present).sum((0, 2))
            self.motion_count += present.sum((0, 2))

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
            # per object and step: |mean predicted - mean true flow| over the object's pixels
            "object_motion_error": float(self.motion_sum.sum()) / float(self.motion_count.sum().clamp_min(1)),
            "object_motion_zero_flow": float(self.motion_zero_sum.sum()) / float(self.motion_count.sum().clamp_min(1)),
            "object_motion_error_per_step": (self.motion_sum / self.motion_count.clamp_min(1)).tolist(),
        }


def _model_device(model: torch.nn.Module) -> torch.device:
    return next(model.parameters()).device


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
            loss, _ = model.training_loss(data.training_input(idx, device, labels=bool(getattr(model, "reads_labels", False))))
            total += float(loss) * len(idx)
            bar.update(len(idx))
    finally:
        bar.close()
        model.train(was_training)
    return total / max(n, 1)


REPS = {"R_p": keys.R_P, "R_v": keys.R_V, "R_m": keys.R_M}  # the names of densephys.analysis.probes.REP_NAMES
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

    The model gets :meth:`Sequences.model_input` (no flow supervision: only the observed motion of past interactions); the ground-truth flow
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
    acc = _Extraction(FlowStats.zeros(data.steps), features, slot, pool, keep_predictions)
    n = len(data)
    bar = tqdm(total=n, desc=desc, unit="seq", disable=not progress, dynamic_ncols=True, leave=False)
    try:
        for idx in iterate_batches(n, batch_size, shuffle=False):
            td = data.model_input(idx, device)
            with model.set_recurrent_mode(True):
                td = model(td)
            acc.take(td, data, idx)
            bar.update(len(idx))
    finally:
        bar.close()
        model.train(was_training)
    return acc.result(data)


@dataclasses.dataclass
class _Extraction:
    """What :func:`extract_representations` gathers batch by batch: the flow statistics, each
    representation's features and kind, the first ``keep_predictions`` predicted flows."""

    stats: FlowStats
    features: bool
    slot: int
    pool: int
    keep_predictions: int
    has_flow: bool = False
    reps: dict[str, list[torch.Tensor]] = dataclasses.field(default_factory=dict)
    kinds: dict[str, str] = dataclasses.field(default_factory=dict)
    kept: list[torch.Tensor] = dataclasses.field(default_factory=list)

    def take(self, td, data: Sequences, idx: torch.Tensor) -> None:
        """Add the model's output ``td`` for the sequences ``idx`` of ``data``."""
        names = set(td.keys(include_nested=True))
        if keys.PRED_FLOW in names:
            self.has_flow = True
            pred = td.get(keys.PRED_FLOW)
            self.stats.add(pred, data.flow[idx], data.segmentation[idx])
            if self.keep_predictions and sum(len(k) for k in self.kept) < self.keep_predictions:
                self.kept.append(pred[: self.keep_predictions - sum(len(k) for k in self.kept)].float().cpu())
        if self.features:
            for name, key in REPS.items():
                if key in names:
                    f, self.kinds[name] = _features(td.get(key), data.segmentation[idx], name, self.slot, self.pool)
                    self.reps.setdefault(name, []).append(f)

    def result(self, data: Sequences) -> dict[str, Any]:
        """:func:`extract_representations`' result (its Returns)."""
        slot = self.slot
        out: dict[str, Any] = {
            "flow": self.stats.result() if self.has_flow else None,
            "mass_bin": data.mass_bin[:, slot].numpy(),
            "friction_bin": data.friction_bin[:, slot].numpy(),
            "material": data.material[:, slot].numpy(),
        }
        if self.features:
            for name, chunks in self.reps.items():
                out[name] = torch.cat(chunks, 0).numpy()
            out["feature_kind"] = self.kinds
        if self.keep_predictions and self.has_flow:
            out["pred_flow"] = torch.cat(self.kept, 0)
        return out
