"""Models of densephys: DensePhysNet and its building blocks (see :mod:`.densephysnet`)."""

from densephys.models.densephysnet import (
    DensePhysNet,
    DensePhysNetConfig,
    DensePhysNetOutput,
    cross_convolution,
    flops_per_frame,
    forward_splat,
    normalize_depth,
)

__all__ = [
    "DensePhysNet",
    "DensePhysNetConfig",
    "DensePhysNetOutput",
    "cross_convolution",
    "flops_per_frame",
    "forward_splat",
    "normalize_depth",
]
