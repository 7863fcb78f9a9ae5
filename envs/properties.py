"""Samplers of per-object physical properties (mass, friction, material label).

A sampler is chosen by name in the env config (``property_sampler``) from :data:`SAMPLERS`.
``sample(rng, n)`` returns one :class:`Properties` row per object. Friction is the nominal
coefficient of the object against the table (see ``DensePhysTask`` for how it is realised in
SAPIEN); mass in kg.

- ``uniform``: mass U[0.11, 0.2], friction U[0.4, 0.7] (the paper's training range).
- ``materials``: one of plastic (m [0.11, 0.14], mu [0.4, 0.6]), wood (m [0.11, 0.14],
  mu [0.8, 1.0]) or metal (m [0.17, 0.20], mu [0.4, 0.6]), label 0 / 1 / 2.
- ``grid``: mass and friction each one of 30 discrete values (m 0.11..0.2, mu 0.4..0.7),
  labels ``mass_bin`` / ``friction_bin`` 0..29 for the 30-way decoders.
- ``common``: m U[0.15, 0.16], mu U[0.6, 0.8] (slide-to-target, common objects).
- ``uncommon``: m in [0.11, 0.13] or [0.18, 0.2], mu in [0.4, 0.5] or [0.9, 1.0].

Every sampler also reports ``mass_bin`` / ``friction_bin``: the index of the nearest of the 30
grid values (clipped to the grid range), so 30-way probes work on any data.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NUM_BINS = 30
MASS_GRID = np.linspace(0.11, 0.20, NUM_BINS)
FRICTION_GRID = np.linspace(0.4, 0.7, NUM_BINS)
MATERIALS = {"plastic": ((0.11, 0.14), (0.4, 0.6)), "wood": ((0.11, 0.14), (0.8, 1.0)), "metal": ((0.17, 0.20), (0.4, 0.6))}
MATERIAL_NAMES = tuple(MATERIALS)


@dataclass
class Properties:
    """Sampled properties of ``n`` objects (numpy arrays of length n)."""

    mass: np.ndarray
    friction: np.ndarray
    material: np.ndarray  # int, -1 when the sampler has no material labels

    @property
    def mass_bin(self) -> np.ndarray:
        return _nearest_bin(self.mass, MASS_GRID)

    @property
    def friction_bin(self) -> np.ndarray:
        return _nearest_bin(self.friction, FRICTION_GRID)


def _nearest_bin(x: np.ndarray, grid: np.ndarray) -> np.ndarray:
    return np.abs(np.asarray(x)[:, None] - grid[None]).argmin(1).astype(np.int64)


def _uniform(rng, n):
    return Properties(rng.uniform(0.11, 0.20, n), rng.uniform(0.4, 0.7, n), np.full(n, -1))


def _materials(rng, n):
    mat = rng.integers(0, len(MATERIALS), n)
    ranges = [MATERIALS[MATERIAL_NAMES[k]] for k in mat]
    mass = np.array([rng.uniform(*m) for m, _ in ranges])
    fric = np.array([rng.uniform(*f) for _, f in ranges])
    return Properties(mass, fric, mat.astype(np.int64))


def _grid(rng, n):
    return Properties(MASS_GRID[rng.integers(0, NUM_BINS, n)], FRICTION_GRID[rng.integers(0, NUM_BINS, n)], np.full(n, -1))


def _common(rng, n):
    return Properties(rng.uniform(0.15, 0.16, n), rng.uniform(0.6, 0.8, n), np.full(n, -1))


def _two_ranges(rng, n, lo, hi):
    pick = rng.integers(0, 2, n)
    return np.where(pick == 0, rng.uniform(*lo, n), rng.uniform(*hi, n))


def _uncommon(rng, n):
    return Properties(_two_ranges(rng, n, (0.11, 0.13), (0.18, 0.20)), _two_ranges(rng, n, (0.4, 0.5), (0.9, 1.0)), np.full(n, -1))


SAMPLERS = {"uniform": _uniform, "materials": _materials, "grid": _grid, "common": _common, "uncommon": _uncommon}
FRICTION_MAX = 1.0
FRICTION_MIN = 0.4
MASS_MIN = 0.11


def sample_properties(name: str, rng: np.random.Generator, n: int) -> Properties:
    """Draw properties of ``n`` objects from the sampler ``name`` (one of :data:`SAMPLERS`)."""
    if name not in SAMPLERS:
        raise ValueError(f"property_sampler must be one of {sorted(SAMPLERS)}, got {name!r}")
    return SAMPLERS[name](rng, n)
