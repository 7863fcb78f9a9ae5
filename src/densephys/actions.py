"""The interaction vocabulary and the encoded action vector the model reads.

An action is five integers (see :mod:`densephys.keys`):

======== ======================================== =========
field    meaning                                  range
======== ======================================== =========
type     0 slide, 1 collide, 2 slow push          0..2
object   object slot acted on                     0..max_objects-1
direction approach direction of a slide / push:   0..15
         the object is pushed towards angle
         ``2*pi*direction/16`` (world xy, x = image right, y = image up)
speed    slide speed index into ``slide_speeds``  0..3
side     collide: 0 the striker comes from the    0..1
         left ramp (-x), 1 from the right (+x)
======== ======================================== =========

Fields that do not apply to an interaction (speed and side of a slow push, direction and speed
of a collision, ...) are ignored by the env and encoded as zeros.

The encoded action vector (``ACTION_VECTOR``, ``ACTION_VECTOR_DIM`` = 27 floats) is::

    [0:3]    one-hot interaction type (slide, collide, slow push)
    [3:19]   one-hot direction (slide and slow push; zeros for collide)
    [19:23]  one-hot speed (slide only)
    [23:25]  one-hot side (collide only)
    [25:27]  centroid of the acted-on object's silhouette in the current segmentation,
             (column, row) normalised to [-1, 1]: this is how the model knows which object
             is acted on in a multi-object scene (0, 0 if the object is not visible)
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from densephys import keys

__all__ = [
    "INTERACTIONS", "SLIDE", "COLLIDE", "SLOW_PUSH", "NUM_TYPES", "NUM_DIRECTIONS", "NUM_SPEEDS", "NUM_SIDES",
    "ACTION_VECTOR_DIM", "PUSH_INDICES", "ACTION_FIELDS", "FIELD_NAMES", "direction_angle", "object_centroids", "encode_action",
]

INTERACTIONS = ("slide", "collide", "slow_push")
"""Interaction names, indexed by the ``type`` field."""
SLIDE, COLLIDE, SLOW_PUSH = 0, 1, 2
NUM_TYPES = len(INTERACTIONS)
NUM_DIRECTIONS = 16
NUM_SPEEDS = 4
NUM_SIDES = 2

_OFF_TYPE = 0
_OFF_DIR = _OFF_TYPE + NUM_TYPES
_OFF_SPEED = _OFF_DIR + NUM_DIRECTIONS
_OFF_SIDE = _OFF_SPEED + NUM_SPEEDS
_OFF_POS = _OFF_SIDE + NUM_SIDES
ACTION_VECTOR_DIM = _OFF_POS + 2
PUSH_INDICES = tuple(range(_OFF_TYPE, _OFF_DIR)) + tuple(range(_OFF_SPEED, _OFF_SIDE))
"""Indices of the type and speed one-hots in the action vector: what the push was and how fast,
without where it went (the motion it caused shows that)."""

FIELD_NAMES = tuple(k[1] for k in (keys.ACTION_TYPE, keys.ACTION_OBJECT, keys.ACTION_DIRECTION, keys.ACTION_SPEED,
                                   keys.ACTION_SIDE))
"""The action's integer fields in vector order: ``type, object, direction, speed, side``."""

ACTION_FIELDS = {
    keys.ACTION_TYPE: NUM_TYPES,
    keys.ACTION_DIRECTION: NUM_DIRECTIONS,
    keys.ACTION_SPEED: NUM_SPEEDS,
    keys.ACTION_SIDE: NUM_SIDES,
}
"""Number of values of each action field except ``object`` (whose range is ``max_objects``)."""


def direction_angle(direction: torch.Tensor | int) -> torch.Tensor:
    """Angle in radians (world xy plane) towards which a slide/push moves the object."""
    return torch.as_tensor(direction, dtype=torch.float64) * (2 * torch.pi / NUM_DIRECTIONS)


def object_centroids(segmentation: torch.Tensor, num_slots: int) -> torch.Tensor:
    """Normalised silhouette centroids ``[..., num_slots, 2]`` (column, row in [-1, 1]).

    Args:
        segmentation: ``[..., H, W]`` integer map, 0 background, k for slot k-1.
        num_slots: number of object slots.
    """
    h, w = segmentation.shape[-2:]
    seg = segmentation.long()
    ids = torch.arange(1, num_slots + 1, device=seg.device)
    masks = (seg.unsqueeze(-3) == ids.view(-1, 1, 1)).to(torch.float32)  # [..., K, H, W]
    cols = torch.linspace(-1.0, 1.0, w, device=seg.device)
    rows = torch.linspace(-1.0, 1.0, h, device=seg.device)
    area = masks.sum((-1, -2)).clamp_min(1.0)
    cu = (masks.sum(-2) * cols).sum(-1) / area
    cv = (masks.sum(-1) * rows).sum(-1) / area
    return torch.stack([cu, cv], -1)


def encode_action(action: TensorDictBase, segmentation: torch.Tensor, num_slots: int) -> torch.Tensor:
    """Encode an action (the ``"action"`` sub-tensordict) into the model's action vector.

    Args:
        action: tensordict with ``type``, ``object``, ``direction``, ``speed``, ``side``,
            batch size ``B`` (any shape).
        segmentation: ``[*B, H, W]`` segmentation of the observation the action is taken in.
        num_slots: number of object slots of the env (``max_objects``).

    Returns:
        ``[*B, ACTION_VECTOR_DIM]`` float32.
    """
    t = action["type"].long()
    vec = torch.zeros(*t.shape, ACTION_VECTOR_DIM, dtype=torch.float32, device=t.device)
    vec[..., _OFF_TYPE:_OFF_DIR] = torch.nn.functional.one_hot(t, NUM_TYPES).float()
    pushes = (t == SLIDE) | (t == SLOW_PUSH)
    vec[..., _OFF_DIR:_OFF_SPEED] = (
        torch.nn.functional.one_hot(action["direction"].long(), NUM_DIRECTIONS).float() * pushes[..., None]
    )
    vec[..., _OFF_SPEED:_OFF_SIDE] = (
        torch.nn.functional.one_hot(action["speed"].long(), NUM_SPEEDS).float() * (t == SLIDE)[..., None]
    )
    vec[..., _OFF_SIDE:_OFF_POS] = (
        torch.nn.functional.one_hot(action["side"].long(), NUM_SIDES).float() * (t == COLLIDE)[..., None]
    )
    cents = object_centroids(segmentation, num_slots)  # [*B, K, 2]
    obj = action["object"].long().clamp(0, num_slots - 1)
    vec[..., _OFF_POS:] = torch.gather(cents, -2, obj[..., None, None].expand(*obj.shape, 1, 2)).squeeze(-2)
    return vec
