"""The paper's balanced-random exploration policy, as a torchrl policy.

At each step it picks (interaction i, object j) with probability
``(1/2)^{a_ij} / sum_{n,m} (1/2)^{a_nm}``, where ``a_ij`` counts how often interaction i was
applied to object j so far in this sequence (the env's ``keys.INTERACTION_COUNTS`` observation,
so the policy holds no state of its own and copies of it in a ``ParallelEnv`` or a collector
agree), then
draws the interaction's parameters uniformly among those that keep the object inside the
workspace:

- slide / slow push: a speed uniformly, then a direction uniformly among those whose
  conservative end point (object centroid + the longest slide any object in the property range
  could make at that speed, ``v^2 / (2 mu_min g)`` + the contact stroke + a margin) stays
  inside ``|x|, |y| <= workspace_half - margin``; if no direction fits, a lower speed is tried;
- collide: a side uniformly among those whose push (``collide_reach``) keeps the object inside.

This is a *conservative* guard computed from the object's true position (``object_pose``, the
position a robot would read off its depth image). Objects knocked into each other can still go
further, so :func:`densephys.data.collect` also rejects (and deterministically re-draws) any
sequence in which an object left the workspace.

The policy writes ``("action", field)`` and the encoded ``action_vector``
(:func:`densephys.actions.encode_action`).
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from densephys import actions as A
from densephys import keys
from densephys.envs.config import TaskConfig
from densephys.envs.properties import FRICTION_MIN

G = 9.81


class BalancedRandomPolicy(TensorDictModuleBase):
    """Balanced-random exploration (module docs).

    Args:
        config: the env's :class:`TaskConfig` (interactions, speeds, workspace).
        seed: seed of the policy's own random generator (see :meth:`set_seed`).
        margin: distance (m) kept from the workspace border.
        collide_reach: conservative distance (m) a collision can push an object.
    """

    def __init__(self, config: TaskConfig, seed: int = 0, margin: float = 0.01, collide_reach: float = 0.12):
        super().__init__()
        self.config = config
        self.in_keys = [keys.SEGMENTATION, keys.OBJECT_POSE, keys.INTERACTION_COUNTS]
        self.out_keys = [keys.ACTION_TYPE, keys.ACTION_OBJECT, keys.ACTION_DIRECTION, keys.ACTION_SPEED,
                         keys.ACTION_SIDE, keys.ACTION_VECTOR]
        self.types = [A.INTERACTIONS.index(n) for n in config.interactions]
        self.margin = margin
        self.collide_reach = collide_reach
        self.generator = torch.Generator().manual_seed(seed)
        # constants of the workspace guard, built once (per call they cost ~0.2 ms of tiny tensors)
        ang = [2 * math.pi * d / A.NUM_DIRECTIONS for d in range(A.NUM_DIRECTIONS)]
        self._unit = torch.tensor([[math.cos(a), math.sin(a)] for a in ang], dtype=torch.float64)  # [16, 2]
        self._reach = torch.tensor([self.reach(A.SLOW_PUSH, 0)] + [self.reach(A.SLIDE, s) for s in range(A.NUM_SPEEDS)],
                                   dtype=torch.float64)  # [1 + S]
        self._sides = torch.tensor([[1.0, 0.0], [-1.0, 0.0]], dtype=torch.float64)  # side 0 pushes +x

    def set_seed(self, seed: int) -> None:
        """Reseed the generator (the collector does this per sequence)."""
        self.generator.manual_seed(int(seed))

    def reach(self, type_idx: int, speed_idx: int) -> float:
        """Conservative distance (m) that a push of this type and speed can move an object."""
        c = self.config
        if type_idx == A.SLIDE:
            v = c.slide_speeds[speed_idx]
            return v * v / (2 * FRICTION_MIN * G) + c.slide_align_distance + c.slide_contact_stroke + 0.02
        if type_idx == A.SLOW_PUSH:
            return c.slow_push_distance + 0.01
        return self.collide_reach

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        batch = tensordict.batch_size
        flat = tensordict.reshape(-1)
        n = flat.shape[0]
        no = self.config.num_objects
        if keys.INTERACTION_COUNTS not in flat.keys():
            raise KeyError(f"BalancedRandomPolicy reads {keys.INTERACTION_COUNTS!r} (the env's interaction counts "
                           "observation, see densephys.envs.DensePhysEnv); the tensordict has none")
        counts = flat.get(keys.INTERACTION_COUNTS)[:, self.types, :no].to(torch.float64)  # [n, nt, no]
        poses = flat.get(keys.OBJECT_POSE)[:, :no, :2].double()  # [n, no, 2]
        # vectorised over the batch: the pick weights and, for every object, which directions
        # (per slide speed and for the slow push) and collision sides keep it inside
        weights = (0.5 ** counts).flatten(1).float()  # [n, nt * no]
        dir_ok, side_ok = self._valid_parameters(poses)  # [n, no, 1 + NUM_SPEEDS, 16], [n, no, 2]
        out = {k: torch.zeros(n, dtype=torch.int64) for k in A.FIELD_NAMES}
        for b in range(n):  # the random draws, in the generator's order (so datasets stay the same)
            pick = int(torch.multinomial(weights[b], 1, generator=self.generator))
            ti, obj = divmod(pick, no)
            t = self.types[ti]
            out["type"][b], out["object"][b] = t, obj
            d, sp, side = self._draw_parameters(t, poses[b, obj], dir_ok[b, obj], side_ok[b, obj])
            out["direction"][b], out["speed"][b], out["side"][b] = d, sp, side
        for name, val in out.items():
            tensordict.set((keys.ACTION, name), val.reshape(batch))
        act = tensordict.get(keys.ACTION)
        tensordict.set(keys.ACTION_VECTOR, A.encode_action(act, tensordict.get(keys.SEGMENTATION), self.config.max_objects))
        return tensordict

    def _rand(self, k: int) -> int:
        return int(torch.randint(k, (1,), generator=self.generator))

    def _valid_parameters(self, poses: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(dir_ok [n, no, 1 + NUM_SPEEDS, 16], side_ok [n, no, 2])``: index 0 of the third dim
        is the slow push, ``1 + s`` the slide at speed ``s``; True where the push keeps the
        object's centroid inside ``|x|, |y| <= workspace_half - margin``."""
        lim = self.config.workspace_half - self.margin
        end = poses[:, :, None, None, :] + self._unit[None, None, None] * self._reach[None, None, :, None, None]
        dir_ok = (end.abs() <= lim).all(-1)  # [n, no, 1+S, 16]
        side_end = poses[:, :, None, :] + self._sides[None, None] * self.collide_reach  # [n, no, 2, 2]
        return dir_ok, (side_end.abs() <= lim).all(-1)

    def _draw_parameters(self, t: int, p: torch.Tensor, dir_ok: torch.Tensor, side_ok: torch.Tensor) -> tuple[int, int, int]:
        if t == A.COLLIDE:
            flags = side_ok.tolist()
            ok = [s for s in range(A.NUM_SIDES) if flags[s]] or list(range(A.NUM_SIDES))
            return 0, 0, ok[self._rand(len(ok))]
        speed = self._rand(A.NUM_SPEEDS) if t == A.SLIDE else 0
        rows = dir_ok.tolist()  # one conversion, not 16 bool() calls per speed
        for s in range(speed, -1, -1):
            row = rows[1 + s] if t == A.SLIDE else rows[0]
            dirs = [d for d in range(A.NUM_DIRECTIONS) if row[d]]
            if dirs:
                return dirs[self._rand(len(dirs))], s, 0
        # nothing fits even at the lowest speed: push towards the centre
        ang = math.atan2(-float(p[1]), -float(p[0])) % (2 * math.pi)
        return int(round(ang / (2 * math.pi / A.NUM_DIRECTIONS))) % A.NUM_DIRECTIONS, 0, 0
