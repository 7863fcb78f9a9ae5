"""The paper's baselines, with DensePhysNet's tensordict contract.

Every model reads ``keys.DEPTH``, ``keys.ACTION_VECTOR`` and ``keys.IS_INIT`` over ``[B, T]``
(sequence mode) or ``[B]`` (step mode) and writes its representation to ``keys.R_P`` (so the
probes treat all models alike) and, where it has one, ``keys.R_V``. Models that need the
observation after the step read ``("next", keys.DEPTH)`` / ``("next", keys.SEGMENTATION)``.
Each has ``training_loss(td) -> (loss, stats)`` for :mod:`densephys.train` and a class attribute
``predicts_flow`` (whether it writes ``keys.PRED_FLOW``; see :mod:`densephys.models.registry`).

- :class:`ForwardModel`: the single-step forward model, current frame + action -> flow of the
  step. It is DensePhysNet with its memory cut (every step starts from zeros), so its hidden
  features at a step know only that frame and action.
- :class:`InverseModel`: frames before and after -> the action's parameters (type, direction,
  speed, side; cross-entropy on the fields that apply). Representation: its encoder's feature
  map of the frame pair.
- :class:`PushNetModel`: Push-Net-style: an LSTM over (mask, action, next mask) embeddings; a head
  scores how well an action explains the observed outcome given the history, trained to tell
  the true action from another sequence's action at the same step (logistic loss); no
  centre-of-mass head. Representation: the LSTM state, a vector ``[hidden]``.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

from densephys import keys
from densephys import actions as A
from densephys.models.densephysnet import DensePhysNet, normalize_depth



class ForwardModel(DensePhysNet):
    """DensePhysNet without memory: the single-step forward model (module docs)."""

    def __init__(self, config=None, **kwargs):
        super().__init__(config, **kwargs)
        for name in ("observed_flow", "previous_depth"):
            if getattr(self.config, name):
                raise ValueError(f"ForwardModel is single-step: model.{name}=true would give it the last "
                                 f"interaction; use model=densephysnet for that")

    def step(self, depth, action_vector, state=None, is_init=None, observed_flow=None):
        """One step from a zero memory, whatever ``state`` and ``is_init`` say."""
        return super().step(depth, action_vector, None, None)

    def step_candidates(self, depth, action_vectors, state=None, is_init=None, observed_flow=None):
        """Candidate flows from a zero memory, whatever ``state`` and ``is_init`` say."""
        return super().step_candidates(depth, action_vectors, None, None)

    # training_loss: DensePhysNet's (flow MSE of every step); predicts_flow: True


@dataclass(frozen=True)
class BaselineConfig:
    """Sizes of the inverse and Push-Net baselines.

    Attributes:
        channels: feature channels of the convolutional encoders.
        hidden: LSTM / embedding width (Push-Net).
        downsample: stride of the first convolution (as DensePhysNet's ``downsample``).
        depth_scale: depth normalisation (see :func:`densephys.models.normalize_depth`).
    """

    channels: int = 32
    hidden: int = 128
    downsample: int = 2
    depth_scale: float = 0.05

    def __post_init__(self):
        for name in ("channels", "hidden", "downsample"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{type(self).__name__}.{name} must be a positive integer, got {v!r}")


def _encoder(in_ch: int, c: int, downsample: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(in_ch, c, 11, stride=downsample, padding=5), nn.BatchNorm2d(c), nn.ReLU(),
        nn.Conv2d(c, c, 5, padding=2), nn.BatchNorm2d(c), nn.ReLU(),
        nn.Conv2d(c, c, 3, padding=1), nn.BatchNorm2d(c), nn.ReLU(),
        nn.Conv2d(c, c, 3, padding=1),
    )


def action_targets(action: torch.Tensor) -> dict[str, torch.Tensor]:
    """Integer fields (type, direction, speed, side) decoded from ``[..., ACTION_VECTOR_DIM]`` vectors."""
    o = 0
    out = {}
    for name, size in (("type", A.NUM_TYPES), ("direction", A.NUM_DIRECTIONS), ("speed", A.NUM_SPEEDS),
                       ("side", A.NUM_SIDES)):
        out[name] = action[..., o:o + size].argmax(-1)
        o += size
    return out


class _SequenceModule(TensorDictModuleBase):
    """Shared plumbing: DensePhysNet's ``set_recurrent_mode`` signature. These baselines always
    read whole ``[B, T]`` sequences, so the switch changes nothing; it exists so that callers
    can treat every registered model alike."""

    @contextlib.contextmanager
    def set_recurrent_mode(self, mode: bool = True) -> Iterator[_SequenceModule]:
        yield self


class InverseModel(_SequenceModule):
    """Frames before and after -> action parameters (module docs)."""

    predicts_flow = False

    def __init__(self, config: BaselineConfig | None = None, **overrides):
        super().__init__()
        cfg = config or BaselineConfig(**overrides)
        self.config = cfg
        self.in_keys = [keys.DEPTH, keys.NEXT_DEPTH]
        self.out_keys = [keys.R_P, keys.ACTION_LOGITS]
        self.encoder = _encoder(2, cfg.channels, cfg.downsample)
        sizes = {"type": A.NUM_TYPES, "direction": A.NUM_DIRECTIONS, "speed": A.NUM_SPEEDS, "side": A.NUM_SIDES}
        self.heads = nn.ModuleDict({f"{n}_head": nn.Linear(cfg.channels, k) for n, k in sizes.items()})

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        batch = td.batch_size
        d0 = td.get(keys.DEPTH).reshape(-1, *td.get(keys.DEPTH).shape[len(batch):])
        d1 = td.get(keys.NEXT_DEPTH).reshape(d0.shape)
        feat, logits = self.features_and_logits(d0, d1)
        td.set(keys.R_P, feat.reshape(*batch, *feat.shape[1:]))
        for name, value in logits.items():
            td.set((keys.ACTION_LOGITS, name), value.reshape(*batch, -1))
        return td

    def features_and_logits(self, depth: torch.Tensor, next_depth: torch.Tensor) -> tuple[torch.Tensor, dict]:
        """The feature map ``[N, C, h, w]`` of a ``[N, 1, H, W]`` frame pair and the logits of each
        action field (``{"type", "direction", "speed", "side"}`` -> ``[N, size]``). A planner
        gives the goal image as ``next_depth``."""
        s = self.config.depth_scale
        x = torch.cat([normalize_depth(depth, s), normalize_depth(next_depth, s)], 1)
        feat = self.encoder(x)  # [N, C, h, w]
        pooled = F.relu(feat).amax((-1, -2))
        return feat, {name.removesuffix("_head"): head(pooled) for name, head in self.heads.items()}

    def training_loss(self, td: TensorDictBase):
        out = self(td)
        tgt = action_targets(td.get(keys.ACTION_VECTOR))
        t = tgt["type"]
        masks = {"type": torch.ones_like(t, dtype=torch.bool), "direction": (t == A.SLIDE) | (t == A.SLOW_PUSH),
                 "speed": t == A.SLIDE, "side": t == A.COLLIDE}
        loss = 0.0
        stats = {}
        for name, m in masks.items():
            logits = out.get((keys.ACTION_LOGITS, name))
            if m.any():
                ce = F.cross_entropy(logits[m], tgt[name][m])
                loss = loss + ce
                stats[f"ce_{name}"] = ce.detach()
        stats["loss"] = loss.detach()
        return loss, stats


class PushNetModel(_SequenceModule):
    """Push-Net-style recurrent action scorer over silhouettes (module docs)."""

    predicts_flow = False

    def __init__(self, config: BaselineConfig | None = None, **overrides):
        super().__init__()
        cfg = config or BaselineConfig(**overrides)
        self.config = cfg
        self.in_keys = [keys.SEGMENTATION, keys.NEXT_SEGMENTATION, keys.ACTION_VECTOR, keys.IS_INIT]
        self.out_keys = [keys.R_P]
        c, h = cfg.channels, cfg.hidden
        self.encoder = nn.Sequential(_encoder(2, c, cfg.downsample), nn.ReLU(), nn.AdaptiveAvgPool2d(4), nn.Flatten(),
                                     nn.Linear(16 * c, h), nn.ReLU())
        self.action_mlp = nn.Sequential(nn.Linear(A.ACTION_VECTOR_DIM, h), nn.ReLU())
        self.lstm = nn.LSTMCell(2 * h, h)
        self.score = nn.Sequential(nn.Linear(3 * h, h), nn.ReLU(), nn.Linear(h, 1))

    def _embed(self, td: TensorDictBase):
        if td.batch_dims != 2:
            raise ValueError(f"PushNetModel runs on [B, T] sequences, got batch size {tuple(td.batch_size)}")
        b, t = td.batch_size
        seg = td.get(keys.SEGMENTATION)
        e = self.embed_masks((seg > 0).reshape(b * t, *seg.shape[-2:]),
                             (td.get(keys.NEXT_SEGMENTATION) > 0).reshape(b * t, *seg.shape[-2:])).reshape(b, t, -1)
        return e, self.action_mlp(td.get(keys.ACTION_VECTOR).float())

    # ---- step mode (planners): the same computations one step at a time -------------------
    def embed_masks(self, mask: torch.Tensor, next_mask: torch.Tensor) -> torch.Tensor:
        """``[N, hidden]`` embedding of ``[N, H, W]`` masks before and after (or the goal mask)."""
        return self.encoder(torch.stack([mask.float(), next_mask.float()], 1))

    def advance(self, embedding: torch.Tensor, action_vector: torch.Tensor,
                state: tuple[torch.Tensor, torch.Tensor] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """The LSTM state ``(h, c)`` after one observed step (``None``: the zero state)."""
        if state is None:
            z = embedding.new_zeros(embedding.shape[0], self.config.hidden)
            state = (z, z)
        return self.lstm(torch.cat([embedding, self.action_mlp(action_vector.float())], -1), state)

    def score_actions(self, h: torch.Tensor, embedding: torch.Tensor, action_vectors: torch.Tensor) -> torch.Tensor:
        """``[N, K]`` scores of ``K`` candidate actions ``[N, K, action_dim]`` for the outcome
        ``embedding`` ``[N, hidden]`` given the history ``h`` ``[N, hidden]`` (higher: the action
        explains the outcome better)."""
        n, k = action_vectors.shape[:2]
        a = self.action_mlp(action_vectors.float())
        ctx = torch.cat([h, embedding], -1).unsqueeze(1).expand(n, k, -1)
        return self.score(torch.cat([ctx, a], -1)).squeeze(-1)

    def _roll(self, td: TensorDictBase):
        """LSTM over time; returns the states before (``h_prev``) and after (``h``) each step."""
        e, a = self._embed(td)
        b, t, hdim = e.shape
        is_init = td.get(keys.IS_INIT).reshape(b, t)
        h = c = e.new_zeros(b, hdim)
        hs_prev, hs = [], []
        for i in range(t):
            keep = (~is_init[:, i]).float()[:, None]
            h, c = h * keep, c * keep
            hs_prev.append(h)
            h, c = self.lstm(torch.cat([e[:, i], a[:, i]], -1), (h, c))
            hs.append(h)
        return e, a, torch.stack(hs_prev, 1), torch.stack(hs, 1)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        _, _, _, h = self._roll(td)
        td.set(keys.R_P, h)
        return td

    def training_loss(self, td: TensorDictBase):
        e, a, h_prev, h = self._roll(td)
        pos = self.score(torch.cat([h_prev, e, a], -1)).squeeze(-1)
        neg = self.score(torch.cat([h_prev, e, a.roll(1, dims=0)], -1)).squeeze(-1)  # another sequence's action
        loss = F.softplus(-pos).mean() + F.softplus(neg).mean()
        acc = ((pos > 0).float().mean() + (neg < 0).float().mean()) / 2
        return loss, {"loss": loss.detach(), "accuracy": acc.detach()}
