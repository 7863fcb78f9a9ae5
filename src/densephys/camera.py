"""Pixels and metres: the env's camera matrices applied to depth images.

:class:`Camera` holds the OpenCV intrinsic matrix and the world-to-camera extrinsic matrix that
:meth:`densephys.envs.DensePhysEnv.camera_info` gives (and a dataset's metadata keeps), and maps
a depth image's pixels to world points. A planner uses it to turn an object's silhouette, and the
flow predicted for it, into table positions in metres.

Pixel ``(column j, row i)`` is the point ``(u, v) = (j + 0.5, i + 0.5)`` of the OpenCV image
plane (pixel centres); depth is the distance along the camera axis (the env's ``depth``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

__all__ = ["Camera"]


@dataclass(frozen=True)
class Camera:
    """A pinhole camera (OpenCV conventions).

    Attributes:
        intrinsic: ``[3, 3]`` intrinsic matrix (pixels).
        extrinsic: ``[3, 4]`` world-to-camera matrix ``[R | t]``.
    """

    intrinsic: np.ndarray
    extrinsic: np.ndarray

    def __post_init__(self):
        k, e = np.asarray(self.intrinsic, np.float64), np.asarray(self.extrinsic, np.float64)
        if k.shape != (3, 3):
            raise ValueError(f"Camera.intrinsic must be 3x3, got shape {k.shape}")
        if e.shape != (3, 4):
            raise ValueError(f"Camera.extrinsic must be 3x4 (world to camera), got shape {e.shape}")
        object.__setattr__(self, "intrinsic", k)
        object.__setattr__(self, "extrinsic", e)

    @classmethod
    def from_info(cls, info: dict[str, Any]) -> "Camera":
        """From :meth:`DensePhysEnv.camera_info` (``intrinsic_cv``, ``extrinsic_cv``)."""
        try:
            return cls(np.asarray(info["intrinsic_cv"]), np.asarray(info["extrinsic_cv"]))
        except KeyError as e:
            raise ValueError(f"camera info lacks {e.args[0]!r}: expected keys intrinsic_cv and extrinsic_cv") from None

    def backproject(self, u: torch.Tensor, v: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        """World points ``[..., 3]`` of image points ``(u, v)`` at ``depth`` (same shapes)."""
        dt = torch.float64
        k = torch.as_tensor(self.intrinsic, dtype=dt, device=u.device)
        r = torch.as_tensor(self.extrinsic[:, :3], dtype=dt, device=u.device)
        t = torch.as_tensor(self.extrinsic[:, 3], dtype=dt, device=u.device)
        z = depth.to(dt)
        y = (v.to(dt) - k[1, 2]) * z / k[1, 1]
        x = (u.to(dt) - k[0, 2] - k[0, 1] * y / z.clamp_min(1e-9)) * z / k[0, 0]
        cam = torch.stack([x, y, z], -1)
        return (cam - t) @ r  # R^T (p - t), row vectors

    def object_positions(self, depth: torch.Tensor, mask: torch.Tensor,
                         flow: torch.Tensor | None = None) -> torch.Tensor:
        """World xy ``[..., 2]`` of the mean of a silhouette's surface points.

        Args:
            depth: ``[..., 1, H, W]`` metres.
            mask: ``[..., H, W]`` bool, the object's pixels (an empty mask gives NaN).
            flow: optional ``[..., 2, H, W]`` pixels (leading dims broadcast against depth's):
                each pixel is first moved by its flow (columns, rows), at its own depth, as an
                object sliding on the table moves. At a fixed depth the back-projection is linear
                in the pixel, so the flow enters as one weighted mean per image.
        """
        h, w = mask.shape[-2:]
        dev = depth.device
        dt = torch.float64
        rows, cols = torch.meshgrid(torch.arange(h, device=dev, dtype=dt) + 0.5,
                                    torch.arange(w, device=dev, dtype=dt) + 0.5, indexing="ij")
        z = depth[..., 0, :, :].to(dt)
        m = mask.to(dt)
        weight = m / m.sum((-1, -2), keepdim=True)  # NaN where the mask is empty
        pts = self.backproject(cols.expand(mask.shape), rows.expand(mask.shape), torch.where(mask, z, torch.ones_like(z)))
        centre = (pts * weight[..., None]).sum((-2, -3))  # [..., 3]
        if flow is not None:
            k = torch.as_tensor(self.intrinsic, dtype=dt, device=dev)
            r = torch.as_tensor(self.extrinsic[:, :3], dtype=dt, device=dev)
            wz = (weight * torch.where(mask, z, torch.zeros_like(z))).unsqueeze(-3)  # [..., 1, H, W]
            fz = (flow.to(dt) * wz).sum((-1, -2))  # [..., 2]: mean of flow x depth over the silhouette
            dy = fz[..., 1] / k[1, 1]
            dx = (fz[..., 0] - k[0, 1] * dy) / k[0, 0]
            d_cam = torch.stack([dx, dy, torch.zeros_like(dx)], -1)
            centre = centre + d_cam @ r  # R^T d, row vectors
        return centre[..., :2]

    def project(self, points: torch.Tensor) -> torch.Tensor:
        """Image points ``(u, v)`` ``[..., 2]`` of world points ``[..., 3]`` (pixel ``j`` spans
        ``u`` in ``[j, j + 1)``)."""
        dt = torch.float64
        p = torch.as_tensor(points, dtype=dt)
        cam = p @ torch.as_tensor(self.extrinsic[:, :3], dtype=dt).T + torch.as_tensor(self.extrinsic[:, 3], dtype=dt)
        uvw = cam @ torch.as_tensor(self.intrinsic, dtype=dt).T
        return uvw[..., :2] / uvw[..., 2:3]

    def metres_per_pixel(self, depth: float) -> float:
        """The side of a pixel (m) on a plane at ``depth`` facing the camera."""
        return float(depth) / float(self.intrinsic[0, 0])
