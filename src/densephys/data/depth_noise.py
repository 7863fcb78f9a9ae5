"""A consumer depth camera's noise, applied to the simulator's exact depth (the sim-to-real check).

:class:`DepthNoise` degrades a depth image in metres the way a structured-light or active-stereo
camera does, in this order:

1. **Axial noise**, Gaussian, growing with depth squared: ``sigma_z(z) = sigma_0 + sigma_2 *
   (z - z_0)^2`` with ``sigma_0 = 1.2 mm``, ``sigma_2 = 1.9 mm / m^2``, ``z_0 = 0.4 m``: the fit
   Nguyen, Izadi & Lovell (2012, "Modeling Kinect sensor noise for improved 3D reconstruction and
   tracking", 3DIMPVT) give for the Kinect's axial noise at surface angles below about 60
   degrees. At the simulated camera's 0.70 m (table) it is 1.37 mm; at an object's 0.65-0.67 m
   about 1.33 mm.
2. **Quantisation** to ``quantum`` = 1 mm: the 16-bit depth unit a RealSense D400 camera streams by
   default (Intel RealSense D400 Series datasheet: Z16 depth, depth unit 0.001 m), which is also
   the step of a 16-bit PNG in millimetres.
3. **Dropped pixels at depth edges**: a pixel whose 3x3 neighbourhood (before noise) spans more
   than ``edge_jump`` = 1 cm is lost (depth 0) with probability ``edge_dropout`` = 0.5. Both
   cameras lose pixels along depth discontinuities (the projector's shadow, stereo occlusion); the
   rate is our assumption, not a datasheet figure.

Lateral noise (Nguyen et al.: about 0.8-1 px) and temporal correlation are not modelled.
``DepthNoise.none()`` is the identity (no noise, no quantisation, nothing dropped).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np

__all__ = ["DepthNoise", "NOISE_MODELS"]


@dataclass(frozen=True)
class DepthNoise:
    """Noise of a depth camera (metres; see the module docs for the sources).

    Attributes:
        sigma_0: axial noise at ``z_0`` (m).
        sigma_2: growth of the axial noise with ``(z - z_0)^2`` (m per m^2).
        z_0: depth of the smallest noise (m).
        quantum: depth step (m); 0: none.
        edge_jump: depth span of a 3x3 neighbourhood that marks an edge pixel (m).
        edge_dropout: probability that an edge pixel is lost (its depth set to 0).
    """

    sigma_0: float = 0.0012
    sigma_2: float = 0.0019
    z_0: float = 0.4
    quantum: float = 0.001
    edge_jump: float = 0.01
    edge_dropout: float = 0.5

    def __post_init__(self):
        for name, value in asdict(self).items():
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0):
                raise ValueError(f"DepthNoise.{name} must be a finite number >= 0, got {value!r}")
        if self.edge_dropout > 1:
            raise ValueError(f"DepthNoise.edge_dropout is a probability, got {self.edge_dropout!r}")

    @classmethod
    def none(cls) -> "DepthNoise":
        """No noise at all."""
        return cls(sigma_0=0.0, sigma_2=0.0, quantum=0.0, edge_dropout=0.0)

    def sigma(self, depth: np.ndarray) -> np.ndarray:
        """Axial noise (m) at ``depth`` (m)."""
        return self.sigma_0 + self.sigma_2 * (np.asarray(depth) - self.z_0) ** 2

    def apply(self, depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """``depth`` ``[H, W]`` (metres, 0 = no reading) degraded: float32, 0 where dropped."""
        d = np.asarray(depth, dtype=np.float64)
        valid = d > 0
        out = d + rng.standard_normal(d.shape) * self.sigma(d)
        if self.quantum > 0:
            out = np.round(out / self.quantum) * self.quantum
        if self.edge_dropout > 0:
            d32 = d.astype(np.float32)
            kernel = np.ones((3, 3), np.uint8)
            span = cv2.dilate(d32, kernel) - cv2.erode(d32, kernel)
            out[(span > self.edge_jump) & (rng.random(d.shape) < self.edge_dropout)] = 0.0
        return np.where(valid, np.clip(out, 0.0, None), 0.0).astype(np.float32)


NOISE_MODELS = {"none": DepthNoise.none(), "kinect": DepthNoise()}
"""Named noise models of the export (``noise=none|kinect``)."""
