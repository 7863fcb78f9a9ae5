"""Models of densephys: DensePhysNet and its building blocks (see :mod:`.densephysnet`), the
paper's baselines (:mod:`.baselines`) and the registry the main job picks a model from by name
(:mod:`.registry`)."""

from densephys.models.baselines import BaselineConfig, ForwardModel, InverseModel, PushNetModel
from densephys.models.densephysnet import (
    DensePhysNet,
    DensePhysNetConfig,
    DensePhysNetOutput,
    cross_convolution,
    flops_per_frame,
    forward_splat,
    normalize_depth,
    object_mean_error,
)
from densephys.models.registry import (
    MODELS,
    ModelSpec,
    available_models,
    build_config,
    build_model,
    register_model,
)

__all__ = [
    "DensePhysNet",
    "DensePhysNetConfig",
    "DensePhysNetOutput",
    "ForwardModel",
    "InverseModel",
    "PushNetModel",
    "BaselineConfig",
    "MODELS",
    "ModelSpec",
    "available_models",
    "build_config",
    "build_model",
    "register_model",
    "cross_convolution",
    "flops_per_frame",
    "forward_splat",
    "normalize_depth",
    "object_mean_error",
]
