"""densephys.envs: the ManiSkill3 slide/collide task, its torchrl wrapper and ground-truth flow.

The names below load on first use, so that ``densephys.envs.config`` (:class:`TaskConfig`, which
the configs, the data splits and the training pipeline read) imports without SAPIEN or ManiSkill.
Importing :mod:`densephys.envs.task` (which any of the simulator's names here does, e.g.
``from densephys.envs import make_env`` or ``ENV_ID``) registers ``DensePhys-SlideCollide-v1``
with ManiSkill / gymnasium.
"""

from __future__ import annotations

import importlib

_WHERE = {
    "ACTION_VECTOR_DIM": "densephys.actions", "INTERACTIONS": "densephys.actions", "encode_action": "densephys.actions",
    "TaskConfig": "densephys.envs.config",
    "ENV_ID": "densephys.envs.task", "INTERACTION_SETS": "densephys.envs.task", "DensePhysTask": "densephys.envs.task",
    "SlideTarget": "densephys.envs.target", "sample_target": "densephys.envs.target",
    **dict.fromkeys(("OUT_OF_WORKSPACE", "DensePhysEnv", "available_envs", "load_env_config", "make_env"),
                    "densephys.envs.torchrl_env"),
}

__all__ = [
    "ACTION_VECTOR_DIM", "INTERACTIONS", "encode_action", "ENV_ID", "INTERACTION_SETS", "DensePhysTask",
    "TaskConfig", "OUT_OF_WORKSPACE", "DensePhysEnv", "available_envs", "load_env_config", "make_env",
    "SlideTarget", "sample_target",
]


def __getattr__(name: str):
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(_WHERE[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
