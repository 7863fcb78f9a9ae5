"""Object silhouettes from depth alone (background subtraction with OpenCV), as on a real robot.

The table is estimated as the dominant depth of the image (its median, or a given background
depth image of the empty scene); pixels more than ``min_height`` closer to the camera than the
table are foreground; connected components of at least ``min_area`` pixels are the silhouettes
(this removes speckle); an optional morphological opening (``open_kernel``, odd sizes only: an
even kernel's anchor shifts the mask by a pixel) removes thin noise on real depth images. The
default is no opening: at 32-64 px objects are a few pixels wide and a 3x3 opening erases them.

A pixel without a reading (depth 0: a real camera loses pixels along depth edges, see
:mod:`densephys.data.depth_noise`) is neither table nor object by its own value: it takes the
majority of the readings in its 3x3 neighbourhood (foreground where more than half of its valid
neighbours are), and stays background where it has none. Read as a depth of 0 it would be "nearer
than the table" and every dropped table pixel beside an object would join the silhouette.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch


def silhouettes(depth, background=None, min_height: float = 0.005, min_area: int = 3, open_kernel: int = 0) -> np.ndarray:
    """Label the objects of one depth image.

    Args:
        depth: ``[H, W]`` or ``[1, H, W]`` depth in metres (array or tensor).
        background: depth of the empty scene (``[H, W]`` or a scalar); None: the image's median.
        min_height: metres above the table for a pixel to count as object.
        min_area: smallest component kept, in pixels.
        open_kernel: size of the square opening kernel, odd (0 or 1: no opening).

    Returns:
        ``[H, W]`` int32 labels: 0 background, 1..n the components (ordered by OpenCV).
    """
    d = depth.detach().cpu().numpy() if isinstance(depth, torch.Tensor) else np.asarray(depth)
    d = d.astype(np.float32).squeeze()
    if d.ndim != 2:
        raise ValueError(f"depth must be [H, W] or [1, H, W], got shape {tuple(np.shape(depth))}")
    if open_kernel > 1 and open_kernel % 2 == 0:
        raise ValueError(f"open_kernel must be odd (or 0 / 1 for no opening), got {open_kernel}: "
                         "an even kernel shifts the silhouette by a pixel")
    bg = np.median(d[d > 0]) if background is None else np.asarray(background, dtype=np.float32)
    valid = d > 0
    fg = (valid & ((bg - d) > min_height)).astype(np.float32)
    if not valid.all():  # no reading: the majority of the valid 3x3 neighbours
        box = (3, 3)
        votes = cv2.boxFilter(fg, -1, box, normalize=False, borderType=cv2.BORDER_CONSTANT)
        seen = cv2.boxFilter(valid.astype(np.float32), -1, box, normalize=False, borderType=cv2.BORDER_CONSTANT)
        fg = np.where(valid, fg, (2 * votes > seen) & (seen > 0))
    fg = fg.astype(np.uint8)
    if open_kernel > 1:
        fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, np.ones((open_kernel, open_kernel), np.uint8))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(fg, connectivity=8)
    keep = np.zeros(n, dtype=np.int32)
    k = 0
    for i in range(1, n):
        if stats[i, cv2.CC_STAT_AREA] >= min_area:
            k += 1
            keep[i] = k
    return keep[labels]


def silhouette_mask(depth, **kwargs) -> np.ndarray:
    """``[H, W]`` bool: pixels of any object (see :func:`silhouettes`)."""
    return silhouettes(depth, **kwargs) > 0
