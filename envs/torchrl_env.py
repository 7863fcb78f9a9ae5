"""The DensePhys task as a torchrl environment.

:class:`DensePhysEnv` wraps one :class:`~densephys.envs.task.DensePhysTask` (one CPU physics
scene per process) in a torchrl :class:`~torchrl.envs.EnvBase` (batch size ``[]``): one step is
one interaction, run to rest. Use :func:`make_env` to build it from a named config of
``conf/env/`` with keyword overrides, and torchrl's ``ParallelEnv`` (or
:func:`densephys.data.collect`) for several processes.

Example:
    >>> from densephys.envs import make_env
    >>> env = make_env("slide_collide", num_objects=1, resolution=64, seed=0)
    >>> td = env.reset()
    >>> td["depth"].shape, td["segmentation"].dtype
    (torch.Size([1, 64, 64]), torch.uint8)
    >>> td = env.rand_step(td)
    >>> td["next", "flow"].shape
    torch.Size([2, 64, 64])

Seeding: :meth:`set_seed(s)` makes the next reset use episode seed ``s`` (then ``s + 1``, ...);
the episode seed fixes the shapes, properties and initial poses, and with the CPU physics a
given seed and action sequence always give the same rollout, in any process.
"""

from __future__ import annotations

import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from densephys import keys
from densephys import actions as A
from densephys.envs.flow import ground_truth_flow
from densephys.envs.task import DensePhysTask, TaskConfig

OUT_OF_WORKSPACE = keys.OUT_OF_WORKSPACE  # kept for imports from densephys.envs
_WHAT_IF_STREAM = 0x57F1  # the what-if actions' random stream, beside the episode seed


class DensePhysEnv(EnvBase):
    """torchrl env over :class:`DensePhysTask` with metric depth and exact flow.

    Args:
        config: the task's :class:`TaskConfig` (or a dict of its fields).
        seed: episode seed of the first reset (see module docs); ``None`` keeps 0.
        max_steps: interactions per sequence: the step that reaches it sets ``truncated`` (and
            ``done``), so rollouts and collectors see where sequences end; ``None``: never.
        task_cls: the ManiSkill task class (a :class:`DensePhysTask`; e.g.
            :class:`densephys.envs.novel_task.CubeHitTask`), built with ``task_kwargs``.

    Observations (see :mod:`densephys.keys`): ``depth``, ``segmentation``, ``flow`` (zero at
    reset; at ``("next", "flow")`` the flow of the step), ``object_pose``, ``physics``,
    ``is_init`` and ``out_of_workspace``. The action is the composite ``("action", field)``
    of :mod:`densephys.actions`; the type spec is masked to the interactions this env
    offers and the object spec ranges over ``num_objects``.

    Attributes:
        intrinsic: ``[3, 3]`` OpenCV intrinsic matrix of the camera (pixels).
        extrinsic: ``[3, 4]`` OpenCV world-to-camera matrix.
        cam2world_gl: ``[4, 4]`` camera (OpenGL convention) to world.
        timings: accumulated seconds per stage (``physics``, ``render``, ``flow``, ``total``)
            and ``steps`` / ``sim_steps`` counters, for benchmarks.
    """

    batch_locked = True

    def __init__(self, config: TaskConfig | dict | None = None, seed: int | None = None,
                 max_steps: int | None = None, task_cls: type[DensePhysTask] = DensePhysTask, **task_kwargs):
        super().__init__(device="cpu", batch_size=torch.Size([]))
        if config is None:
            config = TaskConfig()
        elif isinstance(config, dict):
            config = TaskConfig.from_dict(config)
        self.config = config
        if max_steps is not None and (isinstance(max_steps, bool) or int(max_steps) != max_steps or max_steps < 1):
            raise ValueError(f"max_steps must be a positive integer or None, got {max_steps!r}")
        self.max_steps = None if max_steps is None else int(max_steps)
        self._step_count = 0
        self._counts = torch.zeros(A.NUM_TYPES, config.max_objects, dtype=torch.int64)
        self.task = task_cls(task_config=config, obs_mode="none", **task_kwargs)
        params = self.task.camera.get_params()
        self.intrinsic = params["intrinsic_cv"][0].numpy().astype(np.float64)
        self.extrinsic = params["extrinsic_cv"][0].numpy().astype(np.float64)
        self.cam2world_gl = params["cam2world_gl"][0].numpy().astype(np.float64)
        self._next_seed = 0 if seed is None else int(seed)
        self._last = None  # (position, segmentation, poses) of the current observation
        self.timings = defaultdict(float)
        self._make_specs()

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        c = self.config
        h = w = c.resolution
        k = c.max_objects
        type_mask = torch.tensor([name in c.interactions for name in A.INTERACTIONS])
        self.action_spec = Composite(
            {
                keys.ACTION: Composite(
                    type=Categorical(A.NUM_TYPES, shape=(), dtype=torch.int64, mask=type_mask),
                    object=Categorical(c.num_objects, shape=(), dtype=torch.int64),
                    direction=Categorical(A.NUM_DIRECTIONS, shape=(), dtype=torch.int64),
                    speed=Categorical(A.NUM_SPEEDS, shape=(), dtype=torch.int64),
                    side=Categorical(A.NUM_SIDES, shape=(), dtype=torch.int64),
                )
            }
        )
        label = lambda low, high: Bounded(low=low, high=high, shape=(k,), dtype=torch.int64)  # noqa: E731
        self.observation_spec = Composite(
            {
                keys.DEPTH: Unbounded(shape=(1, h, w), dtype=torch.float32),
                keys.SEGMENTATION: Bounded(low=0, high=k, shape=(h, w), dtype=torch.uint8),
                keys.FLOW: Unbounded(shape=(2, h, w), dtype=torch.float32),
                keys.OBJECT_POSE: Unbounded(shape=(k, 7), dtype=torch.float32),
                keys.IS_INIT: Categorical(2, shape=(1,), dtype=torch.bool),
                OUT_OF_WORKSPACE: Categorical(2, shape=(1,), dtype=torch.bool),
                keys.INTERACTION_COUNTS: Bounded(low=0, high=2**31, shape=(A.NUM_TYPES, k), dtype=torch.int64),
                keys.PHYSICS: Composite(
                    {
                        keys.MASS: Unbounded(shape=(k,), dtype=torch.float32),
                        keys.FRICTION: Unbounded(shape=(k,), dtype=torch.float32),
                        keys.MATERIAL: label(-1, 2),
                        keys.MASS_BIN: label(-1, 29),
                        keys.FRICTION_BIN: label(-1, 29),
                        keys.SHAPE_ID: label(-1, c.num_shapes - 1),
                        keys.PRESENT: Categorical(2, shape=(k,), dtype=torch.bool),
                    }
                ),
            }
        )
        if c.what_if_actions:
            n = c.what_if_actions
            self.observation_spec[keys.WHAT_IF] = Composite(
                {keys.FLOW: Unbounded(shape=(n, 2, h, w), dtype=torch.float32),
                 keys.ACTION: Unbounded(shape=(n, len(A.FIELD_NAMES)), dtype=torch.int64),
                 keys.ACTION_VECTOR: Unbounded(shape=(n, A.ACTION_VECTOR_DIM), dtype=torch.float32)})
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32)
        self.done_spec = Composite(
            done=Categorical(2, shape=(1,), dtype=torch.bool),
            terminated=Categorical(2, shape=(1,), dtype=torch.bool),
            truncated=Categorical(2, shape=(1,), dtype=torch.bool),
        )

    # ------------------------------------------------------------------ torchrl API
    def _set_seed(self, seed: int | None) -> None:
        self._next_seed = 0 if seed is None else int(seed)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        seed = self._next_seed
        self._next_seed += 1
        self.episode_seed = seed
        self.task.reset(seed=seed)
        self._step_count = 0
        self._counts = torch.zeros_like(self._counts)
        self._what_if_rng = np.random.default_rng([int(seed), _WHAT_IF_STREAM])
        obs = self._observe(flow=None)
        obs[keys.IS_INIT] = torch.ones(1, dtype=torch.bool)
        if self.config.what_if_actions:
            obs[keys.WHAT_IF] = self.observation_spec[keys.WHAT_IF].zero()
        return obs

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        t0 = time.perf_counter()
        act = self.parse_action(tensordict.get(keys.ACTION))
        what_if = self._what_ifs() if self.config.what_if_actions else None
        t_sim = time.perf_counter()
        self.task.run_interaction(act)
        self._step_count += 1
        self._counts = self._counts.clone()
        self._counts[act["type"], act["object"]] += 1
        self.timings["sim_steps"] += self.task.last_interaction_steps
        self.timings["physics"] += time.perf_counter() - t_sim
        obs = self._observe(flow=True)
        obs[keys.IS_INIT] = torch.zeros(1, dtype=torch.bool)
        if what_if is not None:
            obs[keys.WHAT_IF] = what_if
        obs[keys.REWARD] = torch.zeros(1)
        truncated = self.max_steps is not None and self._step_count >= self.max_steps
        obs[keys.DONE] = torch.tensor([truncated])
        obs[keys.TERMINATED] = torch.zeros(1, dtype=torch.bool)
        obs[keys.TRUNCATED] = torch.tensor([truncated])
        self.timings["total"] += time.perf_counter() - t0
        self.timings["steps"] += 1
        return obs

    def sample_what_if_actions(self) -> list[dict[str, int]]:
        """``what_if_actions`` random interactions: type uniform over the offered ones, object over
        the scene's, direction, speed and side uniform; drawn from the episode seed's own stream."""
        c, rng = self.config, self._what_if_rng
        types = [A.INTERACTIONS.index(name) for name in c.interactions]
        sizes = {"object": c.num_objects, "direction": A.NUM_DIRECTIONS, "speed": A.NUM_SPEEDS, "side": A.NUM_SIDES}
        return [{"type": int(rng.choice(types)), **{f: int(rng.integers(n)) for f, n in sizes.items()}}
                for _ in range(c.what_if_actions)]

    def _what_ifs(self) -> TensorDict:
        """The ``keys.WHAT_IF`` entry of this step: K sampled interactions simulated from the
        current state (each restored, see :meth:`DensePhysTask.what_if`) and their exact flows."""
        t0 = time.perf_counter()
        pos, seg, poses = self._last
        acts = self.sample_what_if_actions()
        flows = [ground_truth_flow(pos, seg, self.cam2world_gl, self.intrinsic, poses, self.task.what_if(a))
                 for a in acts]
        fields = torch.tensor([[a[f] for f in A.FIELD_NAMES] for a in acts], dtype=torch.int64)
        action = TensorDict({f: fields[:, i] for i, f in enumerate(A.FIELD_NAMES)}, batch_size=[len(acts)])
        segs = torch.from_numpy(seg).expand(len(acts), *seg.shape)
        self.timings["what_if"] += time.perf_counter() - t0
        return TensorDict({keys.FLOW: torch.from_numpy(np.stack(flows)), keys.ACTION: fields,
                           keys.ACTION_VECTOR: A.encode_action(action, segs, self.config.max_objects)})

    def parse_action(self, action: TensorDictBase | dict) -> dict[str, int]:
        """Check an action (``"action"`` sub-tensordict or dict of ints); raises ValueError if invalid."""
        if action is None:
            raise ValueError("the tensordict has no 'action' entry: expected ('action', type|object|direction|speed|side)")
        return self.task.parse_action({n: action[n] for n in A.FIELD_NAMES})

    def _observe(self, flow) -> TensorDict:
        t0 = time.perf_counter()
        pos, seg = self.task.render_camera()
        poses = self.task.object_poses()
        t1 = time.perf_counter()
        self.timings["render"] += t1 - t0
        h, w = seg.shape
        if flow and self._last is not None:
            last_pos, last_seg, last_poses = self._last
            f = ground_truth_flow(last_pos, last_seg, self.cam2world_gl, self.intrinsic, last_poses, poses)
        else:
            f = np.zeros((2, h, w), dtype=np.float32)
        self.timings["flow"] += time.perf_counter() - t1
        self._last = (pos, seg, poses)
        phys = self.task.physics()
        return TensorDict(
            {
                keys.DEPTH: torch.from_numpy(np.ascontiguousarray(-pos[None, ..., 2])).float(),
                keys.SEGMENTATION: torch.from_numpy(seg),
                keys.FLOW: torch.from_numpy(f),
                keys.OBJECT_POSE: torch.from_numpy(poses),
                OUT_OF_WORKSPACE: torch.tensor([self.task.out_of_workspace()]),
                keys.INTERACTION_COUNTS: self._counts,
                keys.PHYSICS: {
                    keys.MASS: torch.from_numpy(phys["mass"]),
                    keys.FRICTION: torch.from_numpy(phys["friction"]),
                    keys.MATERIAL: torch.from_numpy(phys["material"]),
                    keys.MASS_BIN: torch.from_numpy(phys["mass_bin"]),
                    keys.FRICTION_BIN: torch.from_numpy(phys["friction_bin"]),
                    keys.SHAPE_ID: torch.from_numpy(phys["shape_id"]),
                    keys.PRESENT: torch.from_numpy(phys["present"]),
                },
            },
            batch_size=[],
        )

    def camera_info(self) -> dict:
        """Camera intrinsics / extrinsics and image size as plain lists (for metadata files)."""
        return {
            "width": self.config.resolution,
            "height": self.config.resolution,
            "intrinsic_cv": self.intrinsic.tolist(),
            "extrinsic_cv": self.extrinsic.tolist(),
            "cam2world_gl": self.cam2world_gl.tolist(),
        }

    def close(self, *, raise_if_closed: bool = True):
        task = getattr(self, "task", None)
        if task is not None:
            task.close()
            self.task = None
        try:
            super().close(raise_if_closed=raise_if_closed)
        except TypeError:  # older torchrl signature
            super().close()


def env_config_dir() -> Path:
    """The folder of the ``env`` config group (``conf/env``, shipped as ``densephys.conf``)."""
    from importlib.resources import files

    return Path(str(files("densephys.conf"))) / "env"


def available_envs() -> list[str]:
    """Names of the env configs (the ``env=`` choices)."""
    return sorted(p.stem for p in env_config_dir().glob("*.yaml"))


def _env_yaml(name: str) -> dict:
    from omegaconf import OmegaConf

    path = env_config_dir() / f"{name}.yaml"
    if not path.exists():
        raise ValueError(f"unknown env {name!r}; expected one of {available_envs()}")
    return OmegaConf.to_container(OmegaConf.load(path))


def load_env_config(name: str, **overrides) -> TaskConfig:
    """The :class:`TaskConfig` of env config ``name`` with ``overrides`` (task field names)."""
    task = _env_yaml(name).get("task", {})
    task.update(overrides)
    return TaskConfig.from_dict(task)


def make_env(name: str = "slide_collide", seed: int | None = None, max_steps: int | None | str = "config",
             **overrides) -> DensePhysEnv:
    """Build the torchrl env of config ``conf/env/<name>.yaml`` (``overrides``: task fields).

    ``max_steps``: interactions per sequence before ``truncated``; by default the config's
    ``steps_per_sequence``, ``None`` for never.

    Example: ``make_env("slide_collide", num_objects=1, resolution=64, seed=0)``.
    """
    if max_steps == "config":
        max_steps = _env_yaml(name).get("steps_per_sequence")
    return DensePhysEnv(load_env_config(name, **overrides), seed=seed, max_steps=max_steps)
