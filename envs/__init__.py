"""densephys.envs: the ManiSkill3 slide/collide task, its torchrl wrapper and ground-truth flow."""

from densephys.envs.actions import ACTION_VECTOR_DIM, INTERACTIONS, encode_action  # noqa: F401
