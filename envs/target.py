"""Slide-to-target: the target as part of the observation (paper 4.3).

:class:`SlideTarget` is a torchrl transform of :class:`~densephys.envs.DensePhysEnv` that adds
``keys.TARGET`` (the world xy the object should slide to), and the goal images
``keys.GOAL_DEPTH`` / ``keys.GOAL_SEGMENTATION`` (the scene rendered with the object moved to
the target, for the inverse and Push-Net-style planners), to every observation, with their specs.
A target is set with :meth:`SlideTarget.set_target` (between steps; :meth:`SlideTarget.observe`
writes it into the tensordict in hand) and cleared at reset.

Example:
    >>> from torchrl.envs import TransformedEnv
    >>> env = TransformedEnv(make_env("slide_collide", num_objects=1), SlideTarget())
    >>> td = env.reset()
    >>> env.transform.set_target([0.05, 0.02])
    >>> td = env.transform.observe(td)       # td["target"] == [0.05, 0.02]

:func:`sample_target` draws targets uniformly in a disc around the object, inside the workspace.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Unbounded
from torchrl.envs import Transform

from densephys import keys

__all__ = ["SlideTarget", "sample_target"]


def sample_target(rng: np.random.Generator, centre, radius: float, workspace_half: float,
                  margin: float = 0.01, max_tries: int = 1000) -> np.ndarray:
    """A point uniform in the disc of ``radius`` (m) around ``centre`` (xy) and inside
    ``|x|, |y| <= workspace_half - margin`` (rejection sampling)."""
    if not radius > 0:
        raise ValueError(f"radius must be positive (m), got {radius!r}")
    lim = workspace_half - margin
    c = np.asarray(centre, dtype=np.float64)[:2]
    for _ in range(max_tries):
        r = radius * math.sqrt(rng.uniform())
        a = rng.uniform(0, 2 * math.pi)
        p = c + r * np.array([math.cos(a), math.sin(a)])
        if abs(p[0]) <= lim and abs(p[1]) <= lim:
            return p
    raise ValueError(f"no target within {radius} m of {c.tolist()} lies inside the workspace (|x|, |y| <= {lim})")


class SlideTarget(Transform):
    """Adds the target and its goal images to the observations (module docs).

    Args:
        slot: the object slot the target is for (the goal image moves this object).
        render_goal: render the goal images when a target is set (else they stay zeros).
        radius: if given (m), every reset draws a target uniformly in this disc around the
            object, inside the workspace (:func:`sample_target`; for collectors); else resets clear it.
        seed: seed of those draws.
    """

    def __init__(self, slot: int = 0, render_goal: bool = True, radius: float | None = None, seed: int = 0):
        super().__init__(in_keys=[], out_keys=[keys.TARGET, keys.GOAL_DEPTH, keys.GOAL_SEGMENTATION])
        self.slot = int(slot)
        self.render_goal = bool(render_goal)
        if radius is not None and not radius > 0:
            raise ValueError(f"radius must be positive (m) or None, got {radius!r}")
        self.radius = radius
        self.rng = np.random.default_rng(seed)
        self._target: torch.Tensor | None = None
        self._goal: tuple[torch.Tensor, torch.Tensor] | None = None

    # ---- the target ----------------------------------------------------------------------
    def _base(self):
        parent = self.parent
        if parent is None:
            raise RuntimeError("SlideTarget is not attached to an env (use TransformedEnv(env, SlideTarget()))")
        return parent.base_env

    def _resolution(self) -> int:
        return int(self._base().config.resolution)

    @property
    def target(self) -> torch.Tensor | None:
        """The current target ``[2]`` (m), or None."""
        return self._target

    def set_target(self, xy) -> None:
        """Set the target (world xy, m) and render its goal images from the current scene."""
        xy = torch.as_tensor(np.asarray(xy, dtype=np.float32).reshape(-1))
        if xy.shape != (2,) or not torch.isfinite(xy).all():
            raise ValueError(f"target must be a finite world xy pair (m), got {xy.tolist()}")
        self._target = xy
        self._goal = None
        if self.render_goal:
            pos, seg = self._base().task.render_object_at(self.slot, xy.tolist())
            self._goal = (torch.from_numpy(np.ascontiguousarray(-pos[None, ..., 2])).float(), torch.from_numpy(seg))

    def clear_target(self) -> None:
        self._target, self._goal = None, None

    def observe(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write the target keys into ``tensordict`` (its root), e.g. after :meth:`set_target`."""
        return self._call(tensordict)

    # ---- torchrl -------------------------------------------------------------------------
    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        n = self._resolution()
        batch = next_tensordict.batch_size
        target = self._target if self._target is not None else torch.full((2,), float("nan"))
        depth, seg = self._goal if self._goal is not None else (torch.zeros(1, n, n), torch.zeros(n, n, dtype=torch.uint8))
        next_tensordict.set(keys.TARGET, target.expand(*batch, 2).clone())
        next_tensordict.set(keys.GOAL_DEPTH, depth.expand(*batch, *depth.shape).clone())
        next_tensordict.set(keys.GOAL_SEGMENTATION, seg.expand(*batch, *seg.shape).clone())
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        self.clear_target()
        if self.radius is not None:
            base = self._base()
            xy = tensordict_reset.get(keys.OBJECT_POSE)[..., self.slot, :2].reshape(-1, 2)[0].double().numpy()
            self.set_target(sample_target(self.rng, xy, self.radius, base.config.workspace_half))
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        n = self._resolution()
        k = int(self._base().config.max_objects)
        observation_spec[keys.TARGET] = Unbounded(shape=(2,), dtype=torch.float32)
        observation_spec[keys.GOAL_DEPTH] = Unbounded(shape=(1, n, n), dtype=torch.float32)
        observation_spec[keys.GOAL_SEGMENTATION] = Bounded(low=0, high=k, shape=(n, n), dtype=torch.uint8)
        return observation_spec
