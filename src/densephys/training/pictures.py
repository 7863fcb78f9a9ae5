"""Pictures of flow fields (colour-coded) and the matplotlib entry point of the reports and experiments."""

from __future__ import annotations

import numpy as np

__all__ = ["flow_to_rgb", "flow_strip", "pyplot"]


def pyplot():
    """matplotlib.pyplot on the Agg backend (files only, no display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def flow_to_rgb(flow: np.ndarray, max_magnitude: float | None = None) -> np.ndarray:
    """Colour-code a flow field: hue = direction, brightness = magnitude (Middlebury-like).

    Args:
        flow: ``[2, H, W]`` (channel 0 along x / columns, channel 1 along y / rows), pixels.
        max_magnitude: magnitude shown at full brightness (default: the field's maximum).

    Returns:
        ``[H, W, 3]`` float RGB in ``[0, 1]``; zero flow is black.
    """
    from matplotlib.colors import hsv_to_rgb

    flow = np.asarray(flow, dtype=np.float64)
    u, v = flow[0], flow[1]
    mag = np.hypot(u, v)
    top = float(mag.max()) if max_magnitude is None else float(max_magnitude)
    top = max(top, 1e-6)
    hue = (np.arctan2(v, u) / (2 * np.pi)) % 1.0
    hsv = np.stack([hue, np.ones_like(hue), np.clip(mag / top, 0.0, 1.0)], axis=-1)
    return hsv_to_rgb(hsv)


def flow_strip(gt: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """One image of a sequence's flows: ground truth on top, prediction below, one column per step.

    Args:
        gt, pred: ``[T, 2, H, W]``.

    Returns:
        ``[2 H + 1, T (W + 1) - 1, 3]`` float RGB (white separators); both rows share one
        magnitude scale per step.
    """
    t, _, h, w = gt.shape
    out = np.ones((2 * h + 1, t * (w + 1) - 1, 3))
    for i in range(t):
        top = max(float(np.hypot(*gt[i]).max()), float(np.hypot(*pred[i]).max()), 1e-6)
        x = i * (w + 1)
        out[:h, x : x + w] = flow_to_rgb(gt[i], top)
        out[h + 1 :, x : x + w] = flow_to_rgb(pred[i], top)
    return out
