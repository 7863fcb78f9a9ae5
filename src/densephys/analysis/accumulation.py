"""Does the ``"evidence"`` memory keep what its own evidence shows? Its rule re-run on its evidence.

A trained evidence memory writes, at every step, its evidence ``E_t`` with a confidence ``c_t``
into a confidence-weighted mean that moves with the objects (``densephys.models.densephysnet``).
:func:`evidence_accumulation` records each step's ``E_t`` and ``c_t`` (the channel mask of
``evidence_by_kind`` included) and the motion that moved the memory, runs the memory's update again
on them, exactly (the ``model`` line reproduces R_p: ``reproduced`` is the largest difference), and
then with one thing changed at a time:

- ``uniform``: the model's own motion, but every step fed weighs alike (``c_t`` = the channel mask);
- ``observed``: the memory moved by each interaction's observed flow instead of the model's own
  motion (its predicted flow, unless ``memory_motion="observed"`` already);
- ``observed_uniform``: and every step fed weighs alike (``c_t`` = the channel mask);
- ``observed_pooled``: and each step's evidence on the object replaced by its mean over the
  object's cells (what a memory that kept one code per object would hold);
- ``evidence``: that step's evidence alone, no memory.

Each line is read as the probe's ridge check reads R_p, but on the object's mean over its feature
cells (object slot 0, 32 features): a ridge regression of each property's bin per step, fit on
``train`` sequences and scored on ``test`` (:func:`densephys.analysis.probes.ridge_bin_errors`).
A line below ``model`` says the memory's rule loses what its own evidence holds, by that much;
no training is involved, so it bounds what that change of the rule could give the trained
evidence (a network trained with the change may write other evidence).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from densephys import keys
from densephys.analysis.diagnostics import _check_model, _confidences
from densephys.analysis.probes import mask_to_rep_resolution, ridge_bin_errors
from densephys.data.sequences import Sequences, iterate_batches

__all__ = ["evidence_accumulation", "check_evidence_memory", "KeptEvidence", "ACCUMULATION_LINES"]

ACCUMULATION_LINES = ("model", "uniform", "observed", "observed_uniform", "observed_pooled", "evidence")
"""The lines of :func:`evidence_accumulation`, in its output's order."""


def check_evidence_memory(model) -> None:
    """Refuse (``ValueError``, naming the fields) a model whose memory this module cannot re-run."""
    _check_model(model)
    cfg = model.config
    if cfg.memory != "evidence" or cfg.evidence_average:
        raise ValueError("re-running the evidence memory's update needs model.memory='evidence' and "
                         f"evidence_average=False, got memory={cfg.memory!r}, evidence_average={cfg.evidence_average!r}")


def _object_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``[N, C]`` the mean of ``x`` ``[N, C, h, w]`` over ``mask`` ``[N, 1, h, w]`` (0 where empty)."""
    return (x * mask).sum((2, 3)) / mask.sum((2, 3)).clamp_min(1)


def _recorded(model, td) -> tuple[list, list, list, list]:
    """Run ``model`` over ``td``: per step its evidence, confidence (masked), output (R_p, flow) and
    the motions (``[N, 2, h, w]`` feature pixels; None at step 0) that moved its memory into that
    step (its own) and that the observed flow gives."""
    from densephys.models.densephysnet import feature_flow

    evidence, motions = [], []
    hook = model.aggregator.register_forward_hook(lambda m, i, o: evidence.append(o.float()))
    own_motion = model._motion

    def motion(*args, **kwargs):  # the model's predicted motion at feature resolution, as step() moves by it
        out = own_motion(*args, **kwargs)
        motions.append(out[1].detach().float())
        return out

    model._motion = motion
    try:
        confs, _, outs = _confidences(model, td)
    finally:
        hook.remove()
        del model._motion
    hw = outs[0].r_p.shape[-2:]
    observed = [None] + [feature_flow(td[keys.FLOW][:, t], hw) for t in range(1, len(outs))]
    own = observed if model.config.memory_motion == "observed" else [None] + motions[:-1]
    return evidence, confs, outs, [own, observed]


def _lines(model, td, lines, rerun: bool = False) -> tuple[dict, list, list, list | None]:
    """``({line: per-step maps}, object-0 masks at feature resolution, the model's step outputs, the
    update re-run unchanged (with ``rerun``, else None))`` of ``td``'s batch: ``model`` is R_p as the
    model has it, ``evidence`` each step's evidence, every other line the update re-run (``uniform``
    with the model's own motion, the ``observed*`` lines with the observed flow)."""
    evidence, confs, outs, (own, observed) = _recorded(model, td)
    r_p = [o.r_p.float() for o in outs]
    masks = [mask_to_rep_resolution(td[keys.SEGMENTATION][:, t] == 1, *r_p[0].shape[-2:]).float()[:, None]
             for t in range(len(r_p))]
    given = {"model": r_p, "evidence": evidence}
    maps = {line: given[line] if line in given else
            _accumulate(evidence, confs, own if line == "uniform" else observed, masks, line) for line in lines}
    return maps, masks, outs, _accumulate(evidence, confs, own, masks, "model") if rerun else None


def _accumulate(evidence, confs, motions, masks, line: str) -> list[torch.Tensor]:
    """The evidence memory's update re-run with ``line``'s change; its mean ``A_t`` per step."""
    from densephys.models.densephysnet import _MIN_CONFIDENCE, forward_splat

    out, mean, weight = [], None, None
    for t, (e, c) in enumerate(zip(evidence, confs)):
        if line in ("uniform", "observed_uniform"):
            c = (c > 0).to(c.dtype)
        if line == "observed_pooled":
            e = torch.where(masks[t] > 0, _object_mean(e, masks[t])[:, :, None, None], e)
        if mean is None or motions[t] is None:
            mean, weight = torch.zeros_like(e), torch.zeros_like(c)
        else:
            moved = forward_splat(torch.cat([mean, weight], 1), motions[t])
            mean, weight = moved.split(e.shape[1], 1)
            weight = weight.clamp_min(0)
        weight = weight + c
        mean = mean + c / weight.clamp_min(_MIN_CONFIDENCE) * (e - mean)
        out.append(mean)
    return out


@torch.no_grad()
def _features(model, data: Sequences, batch_size: int) -> tuple[dict[str, np.ndarray], float]:
    """``{line: [N, T, C]}`` object-mean features of every line, and the largest difference of the
    re-run ``model`` line from the model's own R_p."""
    feats: dict[str, list] = {line: [] for line in ACCUMULATION_LINES}
    worst = 0.0
    for idx in iterate_batches(len(data), batch_size, shuffle=False):
        # a new sequence starts at step 0 of every batch row (the sequences are whole)
        lines, masks, _, again = _lines(model, data.model_input(idx), ACCUMULATION_LINES, rerun=True)
        worst = max(worst, max(float((a - r).abs().max()) for a, r in zip(again, lines["model"])))
        for line in ACCUMULATION_LINES:
            feats[line].append(torch.stack([_object_mean(m, k) for m, k in zip(lines[line], masks)], 1).numpy())
    return {line: np.concatenate(v) for line, v in feats.items()}, worst


def evidence_accumulation(model, train: Sequences, test: Sequences, batch_size: int = 50,
                          num_bins: int = 30) -> dict[str, Any]:
    """Object slot 0's ridge bin error per step of each line of the module docs.

    Returns ``{"friction": {line: [T]}, "mass": {line: [T]}, "reproduced": float, "lines": [...]}``
    (``evidence`` and the ``observed*`` lines at step 0 are the same memory as ``model``'s).
    """
    check_evidence_memory(model)
    if train.steps != test.steps:
        raise ValueError(f"train and test sequences must have as many steps, got {train.steps} and {test.steps}")
    model.eval()
    ftr, _ = _features(model, train, batch_size)
    fte, worst = _features(model, test, batch_size)
    out: dict[str, Any] = {"reproduced": worst, "lines": list(ACCUMULATION_LINES)}
    for name, ytr, yte in (("friction", train.friction_bin[:, 0], test.friction_bin[:, 0]),
                           ("mass", train.mass_bin[:, 0], test.mass_bin[:, 0])):
        ytr, yte = ytr.numpy(), yte.numpy()
        out[name] = {line: [float(ridge_bin_errors(ftr[line][:, t], ytr, fte[line][:, t], yte, num_bins).mean())
                            for t in range(test.steps)] for line in ACCUMULATION_LINES}
    return out


class KeptEvidence(torch.nn.Module):
    """A trained evidence-memory DensePhysNet read through one re-run line of the module docs:
    a recurrent tensordict module (as :func:`densephys.training.validation.extract_representations`
    reads one) writing that line's maps as ``keys.R_P``, the model's own R_p as ``keys.R_V`` (so
    that one probe decodes both on the same fit) and its predicted flow. Read-only: the line's
    maps never reach the model's prediction. ``scripts/probe_kept_evidence.py`` probes a run so."""

    def __init__(self, model, line: str = "observed_uniform"):
        super().__init__()
        if line not in ACCUMULATION_LINES or line in ("model", "evidence"):
            raise ValueError(f"line must be one of {[x for x in ACCUMULATION_LINES if x not in ('model', 'evidence')]}, "
                             f"got {line!r}")
        check_evidence_memory(model)
        self.model, self.line = model, line

    def set_recurrent_mode(self, mode: bool = True):
        import contextlib

        return contextlib.nullcontext()

    @torch.no_grad()
    def forward(self, td):
        lines, _, outs, _ = _lines(self.model, td, (self.line,))
        td.set(keys.R_P, torch.stack(lines[self.line], 1))
        td.set(keys.R_V, torch.stack([o.r_p.float() for o in outs], 1))
        td.set(keys.PRED_FLOW, torch.stack([o.flow.float() for o in outs], 1))
        return td
