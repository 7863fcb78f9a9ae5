"""Why a trained DensePhysNet does or does not keep what its interactions showed: three
measurements on a run's model and a dataset, each a question with a number for an answer.

- :func:`gate_by_region`: the aggregator's gate ``S(g(R_v) [+ h(M)])`` averaged over channels, on
  the object's feature cells and on the background, per step. 1 means "overwrite the memory with
  this frame's evidence", 0 "keep the memory".
- :func:`memory_swap`: how much the last step's predicted flow changes when another sequence's
  memory is swapped in (the state the step before wrote, from the next sequence of the batch), on
  the last frame's object pixels, beside the model's own error there. Near 0: the prediction does
  not read the memory, whatever it holds.
- :func:`loss_split`: the validation squared flow error split into the objects' interior, a 2-px
  ring about their outline (both sides) and the background, and the same error with each object's
  mean predicted flow replaced by its true mean (what is left is the error of the motion's shape:
  rotation and spread; what goes is the error of the object's translation, the part mass and
  friction govern).

- :func:`evidence_share_by_region` (the ``"evidence"`` memory only): the share of this step's
  evidence in the memory after it, ``c_t / W_t``, on the object's cells and on the background, per
  step. A plain mean of the steps gives ``1 / (t + 1)``; a share that stays high at late steps means
  each step still overwrites what the steps before showed. Beside it the mean confidence per step
  and the share of the earlier steps' weight that followed the objects, which say why.
- :func:`property_head_by_step` (the supervised bound only, ``model.property_head_weight > 0``):
  its property head's cross-entropy and D_err (the paper's formula, the head's softmax as p) per
  step and property, against the uniform prior's ``ln 30`` and ~10 bins. It says what the labels
  taught the network to read off R_p, step by step.

``python -m densephys.diagnose run=<run folder> [split=test] [sequences=200]`` prints all of them
that apply (:mod:`densephys.diagnose`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from densephys import keys
from densephys.analysis.probes import d_err, mask_to_rep_resolution
from densephys.data.sequences import Sequences, iterate_batches

__all__ = ["gate_by_region", "evidence_share_by_region", "memory_swap", "loss_split", "property_head_by_step",
           "region_masks", "RING_PX"]

RING_PX = 2
"""Half-width of the ring about each object's outline in :func:`loss_split`, in pixels."""


def _check_model(model) -> None:
    if not hasattr(model, "aggregator") or not hasattr(model, "step"):
        raise ValueError(f"diagnostics need a DensePhysNet (with an aggregator and step()), got {type(model).__name__}")


def _steps(model, td, state=None, capture_gate: bool = False):
    """Run ``model`` step by step over a ``[B, T]`` input; returns per-step outputs (and gates)."""
    gates: list[torch.Tensor] = []
    logits: dict[str, torch.Tensor] = {}
    hooks = []
    if capture_gate:
        agg = model.aggregator
        hooks.append(agg.g.register_forward_hook(lambda m, i, o: logits.__setitem__("g", o)))
        if agg.h is not None:
            hooks.append(agg.h.register_forward_hook(lambda m, i, o: logits.__setitem__("h", o)))
    outs, states = [], []
    try:
        for t in range(td.batch_size[1]):
            states.append(state)
            out = model.step(td[keys.DEPTH][:, t].contiguous(), td[keys.ACTION_VECTOR][:, t].contiguous(), state,
                             td[keys.IS_INIT][:, t], td[keys.FLOW][:, t].contiguous())
            if capture_gate:
                gates.append(torch.sigmoid(logits["g"] + logits.get("h", 0.0)).float())
            outs.append(out)
            state = out.next_state
    finally:
        for h in hooks:
            h.remove()
    return outs, states, gates


@torch.no_grad()
def gate_by_region(model, data: Sequences, batch_size: int = 50, slot: int | None = None) -> dict[str, list[float]]:
    """Mean gate on object cells (any object, or object ``slot``) and on background cells, per step.

    Returns ``{"object": [T], "background": [T]}`` (channel- and cell-averaged gate values).
    """
    _check_model(model)
    model.eval()
    sums = {"object": np.zeros(data.steps), "background": np.zeros(data.steps)}
    counts = {"object": np.zeros(data.steps), "background": np.zeros(data.steps)}
    for idx in iterate_batches(len(data), batch_size, shuffle=False):
        td = data.model_input(idx)
        _, _, gates = _steps(model, td, capture_gate=True)
        seg = td[keys.SEGMENTATION]
        for t, gate in enumerate(gates):
            g = gate.mean(1)  # [B, h, w]
            obj = seg[:, t] > 0 if slot is None else seg[:, t] == slot + 1
            obj = mask_to_rep_resolution(obj, *g.shape[-2:])
            for name, m in (("object", obj), ("background", ~obj)):
                sums[name][t] += float(g[m].sum())
                counts[name][t] += int(m.sum())
    return {k: (sums[k] / np.maximum(counts[k], 1)).tolist() for k in sums}


def _confidences(model, td) -> tuple[list[torch.Tensor], list, list]:
    """The ``"evidence"`` memory's confidence ``c_t`` of every step of ``td`` (ones with
    ``evidence_confidence="uniform"``; times the step's channel mask with ``evidence_by_kind``), the
    state each step read and each step's output."""
    from densephys.models.densephysnet import _MIN_CONFIDENCE

    logits: list[torch.Tensor] = []
    hook = None if model.confidence is None else \
        model.confidence.register_forward_hook(lambda m, i, o: logits.append(o))
    try:
        outs, states, _ = _steps(model, td)
    finally:
        if hook is not None:
            hook.remove()
    if hook is None:  # evidence_confidence="uniform": every step weighs 1
        c = model.config.channels
        confs = [torch.ones_like(out.next_state[:, :c].float()) for out in outs]
    else:
        confs = [F.softplus(logit.float()) + _MIN_CONFIDENCE for logit in logits]
    if model.config.evidence_by_kind:  # the channels this step's kind does not feed weigh 0
        confs = [conf if state is None else conf * model.evidence_mask(model.carried_action(state.float()))
                 for conf, state in zip(confs, states)]
    return confs, states, outs


@torch.no_grad()
def evidence_share_by_region(model, data: Sequences, batch_size: int = 50) -> dict[str, Any]:
    """The ``"evidence"`` memory's weight on each step's evidence, ``c_t / W_t`` (``W_t`` the summed
    confidence after step t, moved with the objects), averaged over channels, on the objects'
    feature cells and on the background, per step; beside it ``1 / (t + 1)``, a plain mean's.

    The share is high late either because the network raises its confidence on late steps or
    because the summed weight does not follow the objects (the splat leaves it behind or mixes it
    with the table's). Two more lines tell these apart, per step and region: ``confidence``, the
    mean ``c_t``; and ``weight_kept``, the mean weight the step found (``W_{t-1}`` moved) over the
    sum of the mean confidences of the steps before it (1: every earlier step's weight followed
    the object; below 1: some was lost on the way).

    With ``model.memory_motion="observed"`` the weight is moved by this step's observed flow
    before it is read, as the model does.

    Returns ``{"object": [T], "background": [T], "plain_mean": [T], "confidence": {region: [T]},
    "weight_kept": {region: [T]}}``.
    """
    from densephys.models.densephysnet import feature_flow, forward_splat

    _check_model(model)
    if getattr(model.config, "memory", None) != "evidence":
        raise ValueError(f"evidence_share_by_region needs model.memory='evidence', got {model.config.memory!r}")
    model.eval()
    c, observed = model.config.channels, model.config.memory_motion == "observed"
    regions = ("object", "background")
    sums = {(q, r): np.zeros(data.steps) for q in ("share", "confidence", "before") for r in regions}
    counts = {r: np.zeros(data.steps) for r in regions}
    for idx in iterate_batches(len(data), batch_size, shuffle=False):
        td = data.model_input(idx)
        confs, states, _ = _confidences(model, td)
        seg = td[keys.SEGMENTATION]
        for t, (conf, state) in enumerate(zip(confs, states)):
            before = torch.zeros_like(conf) if state is None else state[:, c:2 * c].float()
            if observed and state is not None:
                before = forward_splat(before, feature_flow(td[keys.FLOW][:, t], before.shape[-2:]))
            before = torch.where(td[keys.IS_INIT][:, t].view(-1, 1, 1, 1), torch.zeros_like(before),
                                 before.clamp_min(0))
            # a channel this step does not feed (evidence_by_kind) on a cell whose weight moved away: 0 / 0 -> share 0
            share = conf / (before + conf).clamp_min(torch.finfo(conf.dtype).tiny)
            values = {"share": share.mean(1), "confidence": conf.mean(1), "before": before.mean(1)}
            obj = mask_to_rep_resolution(seg[:, t] > 0, *conf.shape[-2:])
            for name, m in zip(regions, (obj, ~obj)):
                for q, v in values.items():
                    sums[q, name][t] += float(v[m].sum())
                counts[name][t] += int(m.sum())
    mean = {k: v / np.maximum(counts[k[1]], 1) for k, v in sums.items()}
    out: dict[str, Any] = {r: mean["share", r].tolist() for r in regions}
    out["plain_mean"] = [1.0 / (t + 1) for t in range(data.steps)]
    out["confidence"] = {r: mean["confidence", r].tolist() for r in regions}
    out["weight_kept"] = {}
    for r in regions:
        earlier = np.concatenate([[0.0], np.cumsum(mean["confidence", r])[:-1]])
        out["weight_kept"][r] = np.where(earlier > 0, mean["before", r] / np.maximum(earlier, 1e-12), np.nan).tolist()
    return out


@torch.no_grad()
def memory_swap(model, data: Sequences, batch_size: int = 50) -> dict[str, float]:
    """The last step run with the next sequence's memory (a batch rolled by one) in place of its own.

    Returns ``{"swap_change": mean |flow(own memory) - flow(swapped memory)| (px) on the last frame's
    object pixels, "own_epe": the model's EPE there, "zero_flow_epe": the true flow's mean magnitude
    there, "swap_epe": the EPE with the swapped memory, "ratio": swap_change / own_epe}``.
    """
    _check_model(model)
    model.eval()
    if len(data) < 2 or data.steps < 2:
        raise ValueError(f"memory_swap needs at least 2 sequences of at least 2 steps, got {len(data)} of {data.steps}")
    tot = {"swap_change": 0.0, "own_epe": 0.0, "zero_flow_epe": 0.0, "swap_epe": 0.0}
    n_px = 0
    last = data.steps - 1
    for idx in iterate_batches(len(data), max(batch_size, 2), shuffle=False):
        if len(idx) < 2:  # a last batch of one: pair it with the sequence before
            idx = torch.cat([idx - 1, idx])
        td = data.model_input(idx)
        outs, states, _ = _steps(model, td)
        state = states[last]
        swapped = model.step(td[keys.DEPTH][:, last].contiguous(), td[keys.ACTION_VECTOR][:, last].contiguous(),
                             None if state is None else state.roll(1, 0), td[keys.IS_INIT][:, last],
                             td[keys.FLOW][:, last].contiguous()).flow.float()
        own = outs[last].flow.float()
        true = data.flow[idx][:, last].float()
        m = (data.segmentation[idx][:, last] > 0)
        norm = lambda x: torch.linalg.vector_norm(x, dim=1)[m]  # noqa: E731
        tot["swap_change"] += float(norm(own - swapped).sum())
        tot["own_epe"] += float(norm(own - true).sum())
        tot["swap_epe"] += float(norm(swapped - true).sum())
        tot["zero_flow_epe"] += float(norm(true).sum())
        n_px += int(m.sum())
    out = {k: v / max(n_px, 1) for k, v in tot.items()}
    out["ratio"] = out["swap_change"] / max(out["own_epe"], 1e-12)
    return out


def region_masks(seg: torch.Tensor, ring: int = RING_PX) -> dict[str, torch.Tensor]:
    """``[N, H, W]`` segmentation -> bool masks ``interior`` (object pixels ``ring`` px or more from
    the outline), ``ring`` (pixels within ``ring`` px of it, inside or outside) and ``background``."""
    obj = (seg > 0).float().unsqueeze(1)
    k = 2 * ring + 1
    dilated = F.max_pool2d(obj, k, stride=1, padding=ring) > 0
    eroded = -F.max_pool2d(-obj, k, stride=1, padding=ring) > 0
    dilated, eroded = dilated[:, 0], eroded[:, 0]
    return {"interior": eroded, "ring": dilated & ~eroded, "background": ~dilated}


def _mean_replaced(pred: torch.Tensor, true: torch.Tensor, seg: torch.Tensor) -> torch.Tensor:
    """``pred`` ``[N, 2, H, W]`` with each object's mean flow (over its pixels in ``seg``) replaced by
    the true one's."""
    out = pred.clone()
    for k in seg.unique().tolist():
        if k == 0:
            continue
        m = (seg == k).unsqueeze(1)  # [N, 1, H, W]
        cnt = m.sum((2, 3), keepdim=True).clamp_min(1)
        shift = ((true - pred) * m).sum((2, 3), keepdim=True) / cnt  # [N, 2, 1, 1]
        out = out + shift * m
    return out


@torch.no_grad()
def loss_split(model, data: Sequences, batch_size: int = 50, ring: int = RING_PX) -> dict[str, Any]:
    """The squared flow error of every step by region, and with the objects' mean flows made exact.

    Returns ``{"mse": total mean squared error (per pixel and channel, the training loss),
    "share": {region: its part of the summed squared error}, "mse_by_region": {region: mean squared
    error per pixel there}, "pixels": {region: fraction of pixels}, "mse_mean_replaced": the total
    with each object's mean predicted flow replaced by the truth's, "translation_share": 1 -
    mse_mean_replaced / mse (the part of the loss that is the objects' mean motion)}``.
    """
    _check_model(model)
    model.eval()
    regions = ("interior", "ring", "background")
    sq = dict.fromkeys(regions, 0.0)
    px = dict.fromkeys(regions, 0)
    total_sq, replaced_sq, total_px = 0.0, 0.0, 0
    for idx in iterate_batches(len(data), batch_size, shuffle=False):
        td = data.model_input(idx)
        outs, _, _ = _steps(model, td)
        for t, out in enumerate(outs):
            pred, true = out.flow.float(), data.flow[idx][:, t].float()
            seg = data.segmentation[idx][:, t]
            err = (pred - true).square().sum(1)  # [N, H, W], both channels
            for name, m in region_masks(seg, ring).items():
                sq[name] += float(err[m].sum())
                px[name] += int(m.sum())
            total_sq += float(err.sum())
            total_px += err.numel()
            replaced_sq += float((_mean_replaced(pred, true, seg) - true).square().sum())
    denom = 2 * total_px  # per pixel and channel, as the training MSE
    mse = total_sq / denom
    return {
        "mse": mse,
        "share": {r: sq[r] / max(total_sq, 1e-30) for r in regions},
        "mse_by_region": {r: sq[r] / max(2 * px[r], 1) for r in regions},
        "pixels": {r: px[r] / max(total_px, 1) for r in regions},
        "mse_mean_replaced": replaced_sq / denom,
        "translation_share": 1.0 - replaced_sq / max(total_sq, 1e-30),
    }


@torch.no_grad()
def property_head_by_step(model, data: Sequences, batch_size: int = 50) -> dict[str, Any]:
    """The supervised bound's head read step by step (eval mode, step mode, observed flow as the
    env gives it): per step, the mean cross-entropy and D_err ``sum_i p_i |i - y|`` of friction and
    of mass over the objects present.

    Returns ``{"friction_ce", "mass_ce", "friction_d_err", "mass_d_err": [T], "prior_ce": ln bins,
    "objects": [T] counts}``.
    """
    _check_model(model)
    if getattr(model, "property_head", None) is None:
        raise ValueError("property_head_by_step needs a model trained with model.property_head_weight > 0")
    model.eval()
    bins = model.config.property_bins
    names = ("friction_ce", "mass_ce", "friction_d_err", "mass_d_err")
    sums = {k: np.zeros(data.steps) for k in names}
    counts = np.zeros(data.steps)
    for idx in iterate_batches(len(data), batch_size, shuffle=False):
        td = data.training_input(idx, labels=True)
        outs, _, _ = _steps(model, td)
        for t, out in enumerate(outs):
            logits, friction, mass = model.property_logits(out.r_p.unsqueeze(1), td[:, t:t + 1])
            for name, part, y in (("friction", logits[:, :bins], friction), ("mass", logits[:, bins:], mass)):
                sums[f"{name}_ce"][t] += float(F.cross_entropy(part.float(), y, reduction="sum"))
                if len(y):  # the paper's D_err of the head's softmax, a mean: times the count for the sum
                    sums[f"{name}_d_err"][t] += d_err(part.float().softmax(-1).double().numpy(), y.numpy()) * len(y)
            counts[t] += len(friction)
    out = {k: (v / np.maximum(counts, 1)).tolist() for k, v in sums.items()}
    out.update(prior_ce=float(np.log(bins)), objects=counts.astype(int).tolist())
    return out
