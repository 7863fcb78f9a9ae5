"""densephys.envs: the ManiSkill3 slide/collide task, its torchrl wrapper and ground-truth flow.

Importing this package registers ``DensePhys-SlideCollide-v1`` with ManiSkill / gymnasium.
"""

from densephys.envs.actions import ACTION_VECTOR_DIM, INTERACTIONS, encode_action
from densephys.envs.task import ENV_ID, INTERACTION_SETS, DensePhysTask, TaskConfig
from densephys.envs.target import SlideTarget, sample_target
from densephys.envs.torchrl_env import OUT_OF_WORKSPACE, DensePhysEnv, available_envs, load_env_config, make_env

__all__ = [
    "ACTION_VECTOR_DIM", "INTERACTIONS", "encode_action", "ENV_ID", "INTERACTION_SETS", "DensePhysTask",
    "TaskConfig", "OUT_OF_WORKSPACE", "DensePhysEnv", "available_envs", "load_env_config", "make_env",
    "SlideTarget", "sample_target",
]
