"""Flow estimated from depth images alone, for data without poses (a real camera's).

The simulator's flow is exact (:mod:`densephys.envs.flow`: poses move each pixel's 3-D point).
A real depth camera gives only the images, so here the flow of an interaction is estimated from
the depth before and after it and the object silhouettes of both frames
(:mod:`densephys.analysis.silhouettes`, tracked to object slots by :func:`track_silhouettes`).
Three estimators (``METHODS``), all on the height map above the table and restricted to the
silhouettes at t (zero elsewhere, as the exact flow is):

- ``rigid`` (the default, chosen by measurement: ``results/cpu/real_path.md``): per object, the
  rigid motion on planes facing the camera (a turn about the camera axis and a shift, every
  pixel at its own depth, so with the camera's intrinsics the top of an object moves more pixels
  than its foot, as perspective has it) that carries its top (the pixels within ``top_band`` of
  its highest: the part both frames see whole, whatever side walls perspective shows) at t onto
  the top at t+1. The shift takes the top's centroid to the new one; the turn is searched over the
  whole circle (every ``coarse_deg``, then refined to ``fine_deg``), scoring the overlap
  (intersection over union of the moved top with the new one) less the mean height difference
  (per ``height_scale``) and a preference for small turns (``turn_penalty`` per half turn), which
  picks the smallest of the turns a symmetric shape cannot tell apart (a cylinder's turn is
  invisible in depth; a box's is known modulo 180 or 90 degrees). Its parameters were tuned on the
  first 60 sequences of the cpu train split; the table's figures are on the test split.
- ``dis`` / ``farneback``: OpenCV's dense optical flow (DIS, Farneback) on the 8-bit height
  image, upsampled ``upsample`` times first (objects are 5-10 px wide at 64x64, less than the
  methods' patches), then masked to the silhouettes at t.

Flow is in pixels, ``[2, H, W]`` float32, channel 0 along columns, 1 along rows, like the exact
flow. Pixel ``(column j, row i)`` has the coordinates ``(j, i)`` here (OpenCV's warp convention);
a flow is a difference of positions, so the half-pixel offset of :mod:`densephys.camera` cancels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["METHODS", "FlowEstimator", "height_map", "track_silhouettes", "rigid_flow", "dense_flow", "score_import",
           "write_check_table"]

METHODS = ("rigid", "dis", "farneback")


def height_map(depth: np.ndarray, background: np.ndarray | float | None = None) -> np.ndarray:
    """``[H, W]`` float32 metres above the table (the background's depth; None: the image's median
    of valid pixels), clipped at 0; invalid (zero) depth gives 0."""
    d = np.asarray(depth, dtype=np.float32).squeeze()
    bg = np.median(d[d > 0]) if background is None else np.asarray(background, dtype=np.float32)
    return np.where(d > 0, np.clip(bg - d, 0.0, None), 0.0).astype(np.float32)


def _centroids(labels: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Centroids ``[n, 2]`` (column, row) and areas ``[n]`` of labels ``1..n`` (NaN where absent)."""
    rows, cols = np.indices(labels.shape)
    out = np.full((n, 2), np.nan)
    area = np.zeros(n)
    for k in range(1, n + 1):
        m = labels == k
        area[k - 1] = m.sum()
        if area[k - 1]:
            out[k - 1] = cols[m].mean(), rows[m].mean()
    return out, area


def _assign(cost: np.ndarray) -> list[tuple[int, int]]:
    from scipy.optimize import linear_sum_assignment

    r, c = linear_sum_assignment(cost)
    return [(int(i), int(j)) for i, j in zip(r, c) if np.isfinite(cost[i, j])]


def track_silhouettes(components: list[np.ndarray], acted: list[int], num_slots: int,
                      first_positions: np.ndarray | None = None, moved_scale: float = 8.0) -> np.ndarray:
    """Object slots of every frame's silhouettes: ``[T + 1, H, W]`` uint8, 0 background, k for slot k-1.

    Frame 0: slot k is the silhouette nearest ``first_positions[k]`` (column, row; a one-to-one
    assignment), or without positions the silhouettes from left to right (by centroid column).
    Frame t+1: each slot goes to the silhouette nearest its last seen centroid, the object acted
    on in interaction t (``acted[t]``) at ``moved_scale`` times less cost per pixel, since it is
    the one expected to move far. Silhouettes left over are background; a slot without a
    silhouette (merged with a touching object, out of view) is absent in that frame.

    Args:
        components: ``T + 1`` label images ``[H, W]`` (0 background, 1..n components), e.g.
            :func:`densephys.analysis.silhouettes.silhouettes`.
        acted: ``T`` slot indices, the object of each interaction.
        num_slots: number of object slots.
        first_positions: optional ``[num_slots, 2]`` pixel positions of the objects in frame 0.
    """
    out = np.zeros((len(components), *components[0].shape), dtype=np.uint8)
    last = np.full((num_slots, 2), np.nan)
    for t, comp in enumerate(components):
        n = int(comp.max())
        cent, _ = _centroids(comp, n)
        if t == 0:
            if first_positions is None:
                order = np.argsort(cent[:, 0], kind="stable")[:num_slots] if n else []
                pairs = [(k, int(j)) for k, j in enumerate(order)]
            else:
                cost = np.linalg.norm(np.asarray(first_positions, float)[:, None] - cent[None], axis=-1)
                known = np.flatnonzero(~np.isnan(cost).any(1)) if n else np.zeros(0, int)
                pairs = [(int(known[i]), j) for i, j in _assign(cost[known])] if len(known) else []
        else:
            cost = np.linalg.norm(last[:, None] - cent[None], axis=-1)
            cost[acted[t - 1]] /= moved_scale
            cost = np.where(np.isnan(cost), np.inf, cost)
            ok = np.isfinite(cost).any(1)
            sub = _assign(cost[ok]) if ok.any() and n else []
            pairs = [(int(np.flatnonzero(ok)[i]), j) for i, j in sub]
        for k, j in pairs:
            out[t][comp == j + 1] = k + 1
            last[k] = cent[j]
    return out


@dataclass(frozen=True)
class FlowEstimator:
    """Flow of one interaction from the depth before and after it (see the module docs).

    Attributes:
        method: one of ``METHODS``.
        coarse_deg / fine_deg: rotation search steps of ``rigid`` (degrees).
        height_scale: metres of mean height difference that cost as much as the whole overlap.
        turn_penalty: score lost per half turn (prefers the smallest of equivalent turns).
        top_band: ``rigid``'s translation moves the centroid of the object's top (the pixels
            within this many metres of its highest), free of the side walls perspective shows.
        upsample: image upsampling of the dense methods.
    """

    method: str = "rigid"
    coarse_deg: float = 3.0
    fine_deg: float = 0.25
    height_scale: float = 0.05
    turn_penalty: float = 0.3
    top_band: float = 0.005
    upsample: int = 4

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"flow method must be one of {', '.join(METHODS)}, got {self.method!r}")
        for name in ("coarse_deg", "fine_deg", "height_scale", "top_band", "upsample"):
            if not getattr(self, name) > 0:
                raise ValueError(f"FlowEstimator.{name} must be positive, got {getattr(self, name)!r}")

    def __call__(self, depth0: np.ndarray, depth1: np.ndarray, slots0: np.ndarray, slots1: np.ndarray,
                 intrinsic: np.ndarray | None = None, background=None) -> np.ndarray:
        """``[2, H, W]`` float32 flow from the depth images (metres) and slot images ``[H, W]`` at t
        and t+1; ``intrinsic``: the ``[3, 3]`` OpenCV camera matrix (None: motion in the image
        plane, every pixel at the same depth); ``background``: the empty table's depth."""
        h0, h1 = height_map(depth0, background), height_map(depth1, background)
        if self.method == "rigid":
            d0, d1 = (np.asarray(d, np.float32).squeeze() for d in (depth0, depth1))
            return rigid_flow(d0, d1, h0, h1, slots0, slots1, intrinsic, self)
        return dense_flow(h0, h1, slots0 > 0, self.method, self.upsample)


class _View:
    """Pixels <-> points on planes facing the camera: ``(column, row, depth)`` to metres and back
    (pixel ``j``'s centre is ``u = j + 0.5``); without intrinsics, pixels themselves."""

    def __init__(self, intrinsic: np.ndarray | None):
        k = None if intrinsic is None else np.asarray(intrinsic, np.float64)
        self.f = (1.0, 1.0) if k is None else (k[0, 0], k[1, 1])
        self.c = (0.5, 0.5) if k is None else (k[0, 2], k[1, 2])
        self.metric = k is not None

    def lift(self, cols, rows, z):
        z = z if self.metric else np.ones_like(cols, dtype=np.float64)
        return (cols + 0.5 - self.c[0]) * z / self.f[0], (rows + 0.5 - self.c[1]) * z / self.f[1], z

    def drop(self, x, y, z):
        return x * self.f[0] / z + self.c[0] - 0.5, y * self.f[1] / z + self.c[1] - 0.5


def _top(height: np.ndarray, band: float) -> np.ndarray:
    """The object's top (pixels within ``band`` of its highest; all, if fewer than 3): the part of
    it both frames see whole, whatever side walls perspective shows."""
    top = height >= height.max() - band
    return top if top.sum() >= 3 else np.ones_like(top)


def _moved(pts, c0, c1, thetas):
    """Points ``pts`` = (x, y, z) [N] turned by each of ``thetas`` [A] about ``c0``, then moved to ``c1``: [A, N]."""
    c, s = np.cos(thetas)[:, None], np.sin(thetas)[:, None]
    dx, dy = pts[0] - c0[0], pts[1] - c0[1]
    return c * dx - s * dy + c1[0], s * dx + c * dy + c1[1]


def _scores(pts, h0, c0, c1, thetas, view: _View, mask1, height1, est: FlowEstimator) -> np.ndarray:
    """Score of each turn ``thetas`` [A] moving object points ``pts`` (heights ``h0``) onto frame t+1."""
    x, y = _moved(pts, c0, c1, thetas)
    mx, my = (a.astype(np.float32) for a in view.drop(x, y, pts[2][None]))
    inside = cv2.remap(mask1, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    h1 = cv2.remap(height1, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    overlap = inside.sum(1)
    iou = overlap / (len(h0) + mask1.sum() - overlap)
    dh = (np.abs(h1 - h0[None]) * inside).sum(1) / np.maximum(overlap, 1e-6)
    return iou - dh / est.height_scale - est.turn_penalty * np.abs(thetas) / math.pi


def _best_turn(pts, h0, c0, c1, view, mask1, height1, est: FlowEstimator) -> float:
    coarse = np.deg2rad(np.arange(-180.0, 180.0, est.coarse_deg))
    best = coarse[np.argmax(_scores(pts, h0, c0, c1, coarse, view, mask1, height1, est))]
    fine = best + np.deg2rad(np.arange(-est.coarse_deg, est.coarse_deg + 1e-9, est.fine_deg))
    fine = (fine + math.pi) % (2 * math.pi) - math.pi
    return float(fine[np.argmax(_scores(pts, h0, c0, c1, fine, view, mask1, height1, est))])


def rigid_flow(depth0: np.ndarray, depth1: np.ndarray, height0: np.ndarray, height1: np.ndarray,
               slots0: np.ndarray, slots1: np.ndarray, intrinsic: np.ndarray | None = None,
               est: FlowEstimator | None = None) -> np.ndarray:
    """``[2, H, W]`` flow: each slot seen in both frames moved rigidly on planes facing the camera,
    every pixel at its own depth (``depth0``, ``depth1``: ``[H, W]`` metres; module docs); heights
    ``[H, W]`` metres above the table."""
    est = est or FlowEstimator()
    view = _View(intrinsic)
    flow = np.zeros((2, *slots0.shape), dtype=np.float32)
    rows, cols = np.indices(slots0.shape)
    for k in np.unique(slots0[slots0 > 0]):
        m0, m1 = slots0 == k, slots1 == k
        if not m1.any():
            continue  # not seen after the interaction: its motion is unknown
        pts = view.lift(cols[m0].astype(np.float64), rows[m0].astype(np.float64), depth0[m0].astype(np.float64))
        x1, y1, _ = view.lift(cols[m1].astype(np.float64), rows[m1].astype(np.float64), depth1[m1].astype(np.float64))
        top0, top1 = _top(height0[m0], est.top_band), _top(height1[m1], est.top_band)
        c0 = np.array([pts[0][top0].mean(), pts[1][top0].mean()])
        c1 = np.array([x1[top1].mean(), y1[top1].mean()])
        target = np.zeros(slots1.shape, np.float32)
        target[rows[m1][top1], cols[m1][top1]] = 1.0
        top_pts = tuple(p[top0] for p in pts)
        theta = _best_turn(top_pts, height0[m0][top0], c0, c1, view, target, height1 * target, est)
        u, v = view.drop(*_moved(pts, c0, c1, np.array([theta])), pts[2][None])
        flow[0][m0] = u[0] - cols[m0]
        flow[1][m0] = v[0] - rows[m0]
    return flow


def _to_8bit(height: np.ndarray, top: float) -> np.ndarray:
    return np.clip(height / max(top, 1e-6) * 255.0, 0, 255).astype(np.uint8)


def dense_flow(height0: np.ndarray, height1: np.ndarray, mask0: np.ndarray, method: str = "dis",
               upsample: int = 4) -> np.ndarray:
    """``[2, H, W]`` OpenCV dense flow (``dis`` or ``farneback``) of the height images, zero off ``mask0``."""
    h, w = mask0.shape
    top = float(max(height0.max(), height1.max()))
    a, b = (cv2.resize(_to_8bit(x, top), (w * upsample, h * upsample), interpolation=cv2.INTER_LINEAR)
            for x in (height0, height1))
    if method == "dis":
        f = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM).calc(a, b, None)
    elif method == "farneback":
        f = cv2.calcOpticalFlowFarneback(a, b, None, 0.5, 5, 15, 3, 5, 1.1, 0)
    else:
        raise ValueError(f"dense flow method must be 'dis' or 'farneback', got {method!r}")
    f = cv2.resize(f, (w, h), interpolation=cv2.INTER_AREA) / upsample
    return (np.moveaxis(f, -1, 0) * mask0[None]).astype(np.float32)


def score_import(source: str, imported: str) -> dict:
    """The estimated flow of a dataset imported from an export of ``source`` against ``source``'s
    exact flow: EPE on the object pixels of the renderer's segmentation at t (``FlowStats``), zero
    flow's, the per-object mean-motion error, and the silhouettes' IoU with the renderer's."""
    import torch

    from densephys import keys
    from densephys.data.reader import dataset_meta, finished, load_dataset
    from densephys.training.validation import FlowStats

    indices = dataset_meta(imported)["imported"]["exported_from"]["indices"]
    pos = {int(i): k for k, i in enumerate(finished(source))}
    exact = load_dataset(source, complete=False)[torch.as_tensor([pos[i] for i in indices])]
    est = load_dataset(imported, verify=True)
    seg, mine = exact.get(keys.SEGMENTATION), est.get(keys.SEGMENTATION)
    stats = FlowStats.zeros(exact.shape[1])
    stats.add(est.get(keys.NEXT_FLOW).float(), exact.get(keys.NEXT_FLOW).float(), seg)
    res = stats.result()
    inter = ((seg > 0) & (mine > 0)).sum().item()
    union = ((seg > 0) | (mine > 0)).sum().item()
    return {"sequences": len(indices), "epe": res["epe"], "zero_flow_epe": res["zero_flow_epe"],
            "epe_per_step": res["epe_per_step"], "object_motion_error": res["object_motion_error"],
            "object_pixels": res["object_pixels"], "silhouette_iou": inter / max(union, 1),
            "same_slots": float((seg == mine).float().mean())}


_TARGETS = {"none": 1.0, "kinect": 1.5}
_NOT_RUN = [
    "## Still to run (CPU-hours no session has had yet)", "",
    "| row | status | commands |", "|---|---|---|",
    "| DensePhysNet trained on estimated vs exact flow, seeds 0-2 | not run | for s in train test: `python -m "
    "densephys.sim2real dataset=data/slide_collide-cpu/$s sequences=null noises=[none] "
    "export_to=data/folders/slide_collide-cpu/$s` then `python -m densephys.collect source=folder "
    "path=data/folders/slide_collide-cpu/$s out=data/estimated/slide_collide-cpu/$s`; then for seed in 0 1 2: "
    "`python -m densephys.train env=slide_collide data_dir=data/estimated run_dir=runs/estimated "
    "train.seed=$seed` (exact flow: the same without data_dir / run_dir). Its validation EPE is against the "
    "estimated flow of the imported test split. |",
    "| clean-trained model evaluated on imported noisy data | one run, not the default (below) | export both "
    "splits with `noises=[kinect] export_to=data/folders_kinect/slide_collide-cpu/$s` and import them to "
    "`data/kinect/slide_collide-cpu/$s` as above, then `python -m densephys.sim2real score=<run folder> "
    "train=data/kinect/slide_collide-cpu/train test=data/kinect/slide_collide-cpu/test` and the same with "
    "`data/slide_collide-cpu` (clean) for the run's own numbers on those sequences |",
    "",
    "First reading of the second row (2026-12-21): the what-if run of seed 0 "
    "(`runs/slide_collide-cpu/densephysnet-wi-e7-s0`, the only finished cpu checkpoint then), scored on the "
    "2000 + 400 sequences of `data/slide_collide-cpu`, clean and through the Kinect-style noise "
    "(`results/cpu/real_path_scores/wi-s0-{clean,kinect}.json`): R_p D_err friction / mass 8.44 / 7.44 clean, "
    "8.23 / 7.65 noisy; flow EPE 2.40 px against the exact flow, 2.16 px against the imported data's estimated "
    "flow (zero flow 9.46 / 9.43). The gap is within the probe's noise, but this model's R_p decodes near "
    "predict-the-middle on both, so it says little about the gap a representation that holds the properties "
    "would show.",
]


def write_check_table(rows: list[dict], results: str, options: dict, command: str) -> str:
    """``<results>.md`` and ``<results>.json`` of the sim-to-real check; returns the .md path."""
    from pathlib import Path

    from densephys.io import atomic_write, write_json

    lines = [f"# The real-data path, checked on simulated data\n\n`{command}`\n",
             "| depth noise | frames | flow | EPE on object pixels (px) | zero flow (px) | object motion error (px) "
             "| silhouette IoU | target | import (s) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        target = _TARGETS.get(r["noise"])
        ok = "" if target is None else (f"<= {target} {'met' if r['epe'] <= target else 'missed'}")
        lines.append(f"| {r['noise']} | {r['format']} | {r['method']} | {r['epe']:.3f} | {r['zero_flow_epe']:.3f} | "
                     f"{r['object_motion_error']:.3f} | {r['silhouette_iou']:.4f} | {ok} | {r['import_seconds']:.0f} |")
    lines += ["", f"{rows[0]['sequences'] if rows else 0} sequences of `{options['dataset']}` from finished sequence "
              f"{options['start']}; see docs/real-data.md for what each column means.", "", *_NOT_RUN]
    Path(results).parent.mkdir(parents=True, exist_ok=True)
    atomic_write(f"{results}.md", lambda p: p.write_text("\n".join(lines) + "\n"))
    write_json(f"{results}.json", {"command": command, "options": options, "rows": rows})
    return f"{results}.md"
