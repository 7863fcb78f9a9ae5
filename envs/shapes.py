"""Procedural object shapes: boxes, cylinders, triangular prisms and convex hulls of a few cm.

No downloads: every shape is generated from its integer id, so shape ``k`` is the same mesh on
every machine. Shape ids ``0 .. num_train_shapes-1`` are the training shapes and the next
``num_test_shapes`` ids are the test shapes (the paper tests on novel shapes); the family of
shape ``k`` is ``FAMILIES[k % 4]``, so both splits hold every family, with different geometry.

Meshes are convex, with a flat bottom at local ``z = 0`` and their footprint centred on the
local origin, so an object stands on the table at pose ``(x, y, 0)`` with a yaw rotation.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from densephys.io import atomic_write

FAMILIES = ("box", "cylinder", "prism", "hull")
SPLITS = ("train", "test")


@dataclass(frozen=True)
class Shape:
    """One procedural shape.

    Attributes:
        shape_id: integer id (train ids first, then test ids).
        family: one of :data:`FAMILIES`.
        vertices: ``[V, 3]`` float64 vertices in metres (convex, bottom at z = 0).
        height: height in metres.
        radius: footprint radius (max horizontal distance of a vertex from the origin), metres.
    """

    shape_id: int
    family: str
    vertices: np.ndarray
    height: float
    radius: float


def make_shape(shape_id: int) -> Shape:
    """Generate shape ``shape_id`` deterministically (sizes: footprint 4-7 cm, height 3-5 cm)."""
    if shape_id < 0:
        raise ValueError(f"shape_id must be >= 0, got {shape_id}")
    rng = np.random.default_rng(10_000 + shape_id)
    family = FAMILIES[shape_id % len(FAMILIES)]
    h = rng.uniform(0.03, 0.05)
    if family == "box":
        a, b = rng.uniform(0.02, 0.035, size=2)
        foot = np.array([[a, b], [-a, b], [-a, -b], [a, -b]])
    elif family == "cylinder":
        r = rng.uniform(0.02, 0.033)
        ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
        foot = r * np.stack([np.cos(ang), np.sin(ang)], -1)
    elif family == "prism":
        r = rng.uniform(0.028, 0.04)
        ang = np.array([0.0, 2 * np.pi / 3, 4 * np.pi / 3]) + rng.uniform(-0.35, 0.35, size=3)
        foot = r * np.stack([np.cos(ang), np.sin(ang)], -1)
    else:  # hull: random polygon footprint, top face shrunk by a random factor
        n = int(rng.integers(5, 9))
        ang = np.sort(rng.uniform(0, 2 * np.pi, size=n))
        rad = rng.uniform(0.022, 0.035, size=n)
        foot = np.stack([rad * np.cos(ang), rad * np.sin(ang)], -1)
    foot = foot - _polygon_centroid(foot)
    top = foot * (rng.uniform(0.7, 1.0) if family == "hull" else 1.0)
    verts = np.concatenate(
        [np.c_[foot, np.zeros(len(foot))], np.c_[top, np.full(len(top), h)]], 0
    )
    radius = float(np.linalg.norm(foot, axis=1).max())
    return Shape(shape_id, family, verts, float(h), radius)


def shape_ids(split: str, num_train: int, num_test: int) -> list[int]:
    """The shape ids of a split (``"train"`` or ``"test"``)."""
    if split == "train":
        return list(range(num_train))
    if split == "test":
        return list(range(num_train, num_train + num_test))
    raise ValueError(f"split must be one of {SPLITS}, got {split!r}")


def _polygon_centroid(p: np.ndarray) -> np.ndarray:
    x, y = p[:, 0], p[:, 1]
    xs, ys = np.roll(x, -1), np.roll(y, -1)
    cross = x * ys - xs * y
    area = cross.sum() / 2
    if abs(area) < 1e-12:
        return p.mean(0)
    return np.array([((x + xs) * cross).sum(), ((y + ys) * cross).sum()]) / (6 * area)


def mesh_file(shape: Shape) -> str:
    """Write the shape's convex hull as a Wavefront OBJ in a cache folder and return its path.

    The folder is ``$DENSEPHYS_CACHE`` or ``~/.cache/densephys/shapes``; files are named by a hash
    of the vertices, written atomically, and reused.
    """
    import trimesh

    root = Path(os.environ.get("DENSEPHYS_CACHE", Path.home() / ".cache" / "densephys")) / "shapes"
    root.mkdir(parents=True, exist_ok=True)
    digest = hashlib.sha1(np.ascontiguousarray(shape.vertices).tobytes()).hexdigest()[:16]
    path = root / f"{shape.family}_{shape.shape_id}_{digest}.obj"
    if not path.exists():
        hull = trimesh.Trimesh(vertices=shape.vertices).convex_hull
        atomic_write(path, lambda tmp: hull.export(tmp, file_type="obj"))
    return str(path)
