"""Exact ground-truth optical flow from depth, segmentation, camera and object poses.

For each pixel of object k visible at time t, its 3-D hit point (from the camera's position
buffer, metres, camera OpenGL frame) is moved to the world, moved rigidly with object k's pose
change ``T_{t+1} T_t^{-1}``, and projected into the camera again; the flow is the difference of
the two projections in pixels (channel 0 along columns / x, channel 1 along rows / y), 0 on the
background. Occlusion at t+1 is not tested: the flow says where the material point goes, visible
or not. For real data (no poses) use image-based flow (OpenCV) instead.
"""

from __future__ import annotations

import numpy as np


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """``[..., 4]`` quaternions (w, x, y, z) -> ``[..., 3, 3]`` rotation matrices."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def pose_to_matrix(pose: np.ndarray) -> np.ndarray:
    """``[..., 7]`` poses (position, quaternion wxyz) -> ``[..., 4, 4]`` homogeneous matrices."""
    pose = np.asarray(pose, dtype=np.float64)
    T = np.zeros(pose.shape[:-1] + (4, 4))
    T[..., :3, :3] = quat_to_matrix(pose[..., 3:])
    T[..., :3, 3] = pose[..., :3]
    T[..., 3, 3] = 1.0
    return T


def project_gl(points_gl: np.ndarray, intrinsic: np.ndarray) -> np.ndarray:
    """Project ``[..., 3]`` points in the camera's OpenGL frame to ``[..., 2]`` pixel (u, v)."""
    x, y, z = points_gl[..., 0], -points_gl[..., 1], -points_gl[..., 2]  # OpenCV frame
    z = np.where(np.abs(z) < 1e-9, 1e-9, z)
    u = intrinsic[0, 0] * x / z + intrinsic[0, 1] * y / z + intrinsic[0, 2]
    v = intrinsic[1, 1] * y / z + intrinsic[1, 2]
    return np.stack([u, v], -1)


def ground_truth_flow(
    position_gl: np.ndarray,
    segmentation: np.ndarray,
    cam2world_gl: np.ndarray,
    intrinsic: np.ndarray,
    poses_before: np.ndarray,
    poses_after: np.ndarray,
) -> np.ndarray:
    """Flow ``[2, H, W]`` float32 in pixels of every object pixel from t to t+1.

    Args:
        position_gl: ``[H, W, 3]`` hit points at t in the camera's OpenGL frame (metres).
        segmentation: ``[H, W]`` at t, 0 background, k for object slot k-1.
        cam2world_gl: ``[4, 4]`` camera (OpenGL frame) to world.
        intrinsic: ``[3, 3]`` OpenCV intrinsic matrix.
        poses_before, poses_after: ``[K, 7]`` world poses of the object slots at t and t+1.
    """
    h, w = segmentation.shape
    flow = np.zeros((2, h, w), dtype=np.float32)
    world2cam = np.linalg.inv(cam2world_gl)
    seg = segmentation.astype(np.int64)
    for k in np.unique(seg):
        if k == 0:
            continue
        mask = seg == k
        p = position_gl[mask].astype(np.float64)  # [N, 3]
        motion = pose_to_matrix(poses_after[k - 1]) @ np.linalg.inv(pose_to_matrix(poses_before[k - 1]))
        M = world2cam @ motion @ cam2world_gl  # camera(t) -> camera(t+1) coordinates of the moved point
        p2 = p @ M[:3, :3].T + M[:3, 3]
        d = project_gl(p2, intrinsic) - project_gl(p, intrinsic)
        flow[0][mask] = d[:, 0]
        flow[1][mask] = d[:, 1]
    return flow
