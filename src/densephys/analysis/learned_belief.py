"""The learned belief: R_p's 30-way decoders read at the current step, as a belief over (friction, mass).

A trained model (DensePhysNet, or any model with the step-mode contract of
:mod:`densephys.models.registry` that writes ``keys.R_P`` and ``("next", keys.MODEL_STATE)``) runs
step by step, its memory in the tensordict under ``keys.MODEL_STATE`` as the planners keep it
(:mod:`densephys.policies.planners`). After ``k`` interactions the frame ``k`` and the memory give
R_p (which does not depend on the next action: the read runs the step with a zero action vector);
its bounding-box features (:func:`~densephys.analysis.probes.bbox_features`, the probe's ``pool``)
go into the friction and mass decoders fit on R_p at step ``k`` of the run's training sequences
(the last fitted step for a later ``k``), and their class probabilities ``p_f [30]``, ``p_m [30]``
make the belief ``p(f, m) = p_f(f) p_m(m)`` (:meth:`~densephys.analysis.observer.Belief.from_marginals`).
The product is the only joint the decoders give: they are two separate classifiers, and nothing
in them models how friction and mass co-vary (on the 30 x 30 grid they are drawn independently,
so the true joint prior is a product too). The belief's marginals are the decoders' own, so its
D_err is the probe's on this sequence.

:meth:`LearnedBelief.advance` runs the step with the action taken: the memory for the next frame,
``("next", keys.MODEL_STATE)``; every executed interaction must pass through it, as in the planners.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from tensordict import TensorDictBase

from densephys import keys
from densephys.analysis.observer import Belief

__all__ = ["LearnedBelief", "PROPERTIES"]

PROPERTIES = ("friction", "mass")


class LearnedBelief:
    """The decoders' posterior read from a model's R_p, step by step (module docs).

    Args:
        model: the trained model (eval mode is set here).
        decoders: ``{step: {"friction": decoder, "mass": decoder}}``, each decoder with
            ``predict_proba(X [1, D]) -> [1, 30]`` (:class:`~densephys.analysis.probes.PropertyDecoder`),
            fit on R_p's features at that step; at least one step.
        pool: the features' pooling (the run's ``probe.pool``).
        action_dim: the length of ``keys.ACTION_VECTOR`` (the zero action of a read).
        slot: the object whose bounding box the features crop.
    """

    def __init__(self, model, decoders: Mapping[int, Mapping[str, object]], pool: int, action_dim: int, slot: int = 0):
        if not decoders:
            raise ValueError("decoders must hold the decoders of at least one step, got none")
        for step, d in decoders.items():
            if set(d) != set(PROPERTIES):
                raise ValueError(f"decoders[{step}] must have {list(PROPERTIES)}, got {sorted(d)}")
        self.model = model.eval()
        self.decoders = {int(k): dict(v) for k, v in decoders.items()}
        self.pool, self.action_dim, self.slot = int(pool), int(action_dim), int(slot)

    def make_tensordict_primer(self, height: int, width: int):
        """The model's primer for ``keys.MODEL_STATE`` (zeros: the memory at a sequence start)."""
        return self.model.make_tensordict_primer(height, width)

    def decoder_step(self, step: int) -> int:
        """The fitted step whose decoders read step ``step`` (the last fitted one at or below it)."""
        if step < 0:
            raise ValueError(f"step must be >= 0, got {step}")
        fitted = sorted(self.decoders)
        return max([s for s in fitted if s <= step], default=fitted[0])

    @torch.no_grad()
    def features(self, td: TensorDictBase) -> np.ndarray:
        """``[1, D]`` R_p's bounding-box features of the un-batched ``td`` (frame, segmentation,
        ``is_init``, memory), as the probe takes them."""
        from densephys.analysis.probes import bbox_features

        names = [k for k in (keys.DEPTH, keys.SEGMENTATION, keys.IS_INIT, keys.MODEL_STATE, keys.FLOW) if k in td.keys()]
        step = td.select(*names).clone(False)
        step.set(keys.ACTION_VECTOR, torch.zeros(*td.batch_size, self.action_dim))
        with self.model.set_recurrent_mode(False):
            r_p = self.model(step).get(keys.R_P).reshape(1, *step.get(keys.R_P).shape[-3:])
        seg = td.get(keys.SEGMENTATION).reshape(1, *td.get(keys.SEGMENTATION).shape[-2:])
        return bbox_features(r_p.float(), seg, slot=self.slot, pool=self.pool, on_empty="full")

    def probabilities(self, td: TensorDictBase, step: int) -> dict[str, np.ndarray]:
        """``{"friction": [30], "mass": [30]}``: the decoders' class probabilities after ``step`` interactions."""
        x = self.features(td)
        dec = self.decoders[self.decoder_step(step)]
        return {prop: np.asarray(dec[prop].predict_proba(x), np.float64)[0] for prop in PROPERTIES}

    def read(self, td: TensorDictBase, step: int) -> Belief:
        """The belief after ``step`` interactions, from the frame and memory in ``td``."""
        p = self.probabilities(td, step)
        return Belief.from_marginals(p["friction"], p["mass"])

    @torch.no_grad()
    def advance(self, td: TensorDictBase) -> TensorDictBase:
        """One step of the model on the action in ``td`` (``keys.ACTION_VECTOR``): writes
        ``("next", keys.MODEL_STATE)``, the memory of the next frame."""
        names = [k for k in (keys.DEPTH, keys.IS_INIT, keys.MODEL_STATE, keys.FLOW, keys.ACTION_VECTOR) if k in td.keys()]
        step = td.select(*names).clone(False)
        with self.model.set_recurrent_mode(False):
            self.model(step)
        td.set((keys.NEXT, keys.MODEL_STATE), step.get((keys.NEXT, keys.MODEL_STATE)))
        return td
