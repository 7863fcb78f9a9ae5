"""A Bayesian ideal observer of friction and mass, and the expected information gain of an action.

The observer holds a belief over the 30 x 30 grid of (friction bin, mass bin) of one object (the
grids of :mod:`densephys.envs.properties`), uniform at the start. Before an interaction it
simulates, from the same pre-interaction state, the object's motion under every hypothesis
(``simulate(action, friction, mass) -> (dx, dy, dyaw)``, in the real env
:func:`task_simulator`, i.e. ``DensePhysTask.what_if``); after it, the observed motion updates the
belief by Bayes' rule under Gaussian observation noise:

    log p(f, m | o_1..k) = log p(f, m | o_1..k-1) - |dxy_obs - dxy(f, m)|^2 / (2 sigma_xy^2)
                                                  - wrap(dyaw_obs - dyaw(f, m))^2 / (2 sigma_yaw^2) + const

The noise (:class:`ObserverConfig`): ``sigma_xy`` defaults to one pixel of the 64 x 64 view
(``2 view_half / 64`` = 6.1 mm): the centroid of a silhouette of ~8 x 8 pixels, each pixel
assigned to the object or not, is located to well under a pixel, so one pixel is a conservative
camera; ``sigma_yaw`` 3 degrees, the orientation of such a silhouette's second moments. The
observation is the exact motion plus a draw of that noise (:meth:`IdealObserver.observe`), so the
observer sees what a camera would, not more.

Cost: the observer simulates every ``stride``-th bin on each axis (and the last one) and
interpolates the simulated motions bilinearly to the full grid; the motions are smooth in the
properties: at ``stride = 2`` (bins 0, 2, ..., 28 and 29: 16 x 16 = 256 what-ifs, 1.1 s on the 2-core machine) the
interpolated displacement of a fast slide is off by 0.14 mm on average over the 900 hypotheses and
2.5 mm at worst, of a 6.1 mm noise (a collision: 0.05 / 1.3 mm; ``tests/test_observer.py`` checks it).

:func:`expected_information_gain` scores a candidate action from the motions it would cause
under a few samples of the belief: the pairwise (Bhattacharyya) lower bound on the mutual
information between the properties and the noisy observation (Kolchinsky & Tracey, 2017),
``-mean_i log mean_j exp(-|mu_i - mu_j|^2_Sigma / 8)``, in nats: 0 when every sample moves the
object the same way, ``log S`` when all ``S`` are told apart.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from densephys.envs.properties import FRICTION_GRID, MASS_GRID, NUM_BINS

__all__ = ["ObserverConfig", "IdealObserver", "Belief", "expected_information_gain", "most_informative",
           "motion_of", "task_simulator", "yaw_of"]

Simulate = Callable[[dict, float, float], np.ndarray]


@dataclass(frozen=True)
class ObserverConfig:
    """The ideal observer's noise model and cost.

    Attributes:
        sigma_xy: std (m) of the observed centroid displacement per axis (default: one pixel of
            the 64 x 64 view of the default task, 0.39 m / 64).
        sigma_yaw_deg: std (degrees) of the observed rotation about z.
        stride: simulate every ``stride``-th grid bin on each axis (and the last), interpolate the rest.
    """

    sigma_xy: float = 0.39 / 64
    sigma_yaw_deg: float = 3.0
    stride: int = 2

    def __post_init__(self):
        for name in ("sigma_xy", "sigma_yaw_deg"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"observer.{name} must be a positive number, got {v!r}")
        if not (isinstance(self.stride, int) and 1 <= self.stride < NUM_BINS):
            raise ValueError(f"observer.stride must be an integer in [1, {NUM_BINS - 1}], got {self.stride!r}")

    @property
    def scale(self) -> np.ndarray:
        """``[3]`` the noise std of (dx, dy, dyaw) in (m, m, rad)."""
        return np.array([self.sigma_xy, self.sigma_xy, math.radians(self.sigma_yaw_deg)])


def yaw_of(q: np.ndarray) -> np.ndarray:
    """Rotation about z (rad) of quaternions ``[..., 4]`` (w, x, y, z)."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=np.float64), -1, 0)
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def motion_of(pose0: np.ndarray, pose1: np.ndarray) -> np.ndarray:
    """``[3]`` planar motion (dx, dy, dyaw) between two poses ``[7]`` (position, quaternion wxyz)."""
    p0, p1 = np.asarray(pose0, np.float64), np.asarray(pose1, np.float64)
    return np.array([p1[0] - p0[0], p1[1] - p0[1], float(_wrap(yaw_of(p1[3:7]) - yaw_of(p0[3:7])))])


def task_simulator(task, slot: int = 0) -> Simulate:
    """``simulate(action, friction, mass)`` of a :class:`~densephys.envs.task.DensePhysTask`: the
    motion of ``slot`` under ``action`` from the scene's current state with those properties
    (``what_if``; the scene is restored)."""

    def simulate(action: dict, friction: float, mass: float) -> np.ndarray:
        before = task.object_poses()[slot]
        after = task.what_if(action, mass=float(mass), friction=float(friction))[slot]
        return motion_of(before, after)

    return simulate


class Belief:
    """A posterior over the (friction bin, mass bin) grid, kept as log-probabilities ``[30, 30]``."""

    def __init__(self, log_p: np.ndarray | None = None):
        self.log_p = np.zeros((NUM_BINS, NUM_BINS)) if log_p is None else np.asarray(log_p, np.float64).copy()
        self.log_p -= _logsumexp(self.log_p)

    @classmethod
    def from_marginals(cls, p_friction: np.ndarray, p_mass: np.ndarray) -> "Belief":
        """The belief ``p(f, m) = p(f) p(m)`` of two independent marginals ``[30]`` (non-negative,
        each normalised here): what two separate 30-way decoders give (:mod:`densephys.analysis.learned_belief`).
        A bin of probability 0 gets log-probability ``-inf``; its marginals are the inputs."""
        logs = []
        for name, q in (("p_friction", p_friction), ("p_mass", p_mass)):
            q = np.asarray(q, np.float64)
            if q.shape != (NUM_BINS,) or not np.isfinite(q).all() or (q < 0).any() or q.sum() <= 0:
                raise ValueError(f"{name} must be {NUM_BINS} non-negative finite probabilities with a positive sum, "
                                 f"got shape {q.shape}" + (f", sum {q.sum():.3g}" if q.shape == (NUM_BINS,) else ""))
            with np.errstate(divide="ignore"):
                logs.append(np.log(q / q.sum()))
        return cls(logs[0][:, None] + logs[1][None, :])

    @property
    def p(self) -> np.ndarray:
        return np.exp(self.log_p)

    def update(self, log_likelihood: np.ndarray) -> None:
        self.log_p = self.log_p + log_likelihood
        self.log_p -= _logsumexp(self.log_p)

    def marginals(self) -> tuple[np.ndarray, np.ndarray]:
        """``(p(friction bin) [30], p(mass bin) [30])``."""
        p = self.p
        return p.sum(1), p.sum(0)

    def d_err(self, friction_bin: int, mass_bin: int) -> tuple[float, float]:
        """The paper's D_err of the marginals, ``sum_i p_i |i - y|``, friction and mass."""
        bins = np.arange(NUM_BINS)
        pf, pm = self.marginals()
        return float(pf @ np.abs(bins - friction_bin)), float(pm @ np.abs(bins - mass_bin))

    def median_error(self, friction_bin: int, mass_bin: int) -> tuple[float, float]:
        """|median of each marginal - the true bin|, friction and mass."""
        return tuple(float(abs(int(np.searchsorted(np.cumsum(p), 0.5)) - y))
                     for p, y in zip(self.marginals(), (friction_bin, mass_bin)))

    def mode(self) -> tuple[int, int]:
        i = int(np.argmax(self.log_p))
        return divmod(i, NUM_BINS)

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``[n, 2]`` (friction bin, mass bin) drawn from the belief."""
        if n < 1:
            raise ValueError(f"the number of belief samples must be >= 1, got {n}")
        flat = rng.choice(NUM_BINS * NUM_BINS, size=n, p=self.p.ravel())
        return np.stack(np.divmod(flat, NUM_BINS), 1)


def _logsumexp(a: np.ndarray) -> float:
    m = float(np.max(a))
    return m + math.log(float(np.exp(a - m).sum()))


class IdealObserver:
    """The ideal observer of one object (module docs).

    Args:
        simulate: ``simulate(action, friction, mass) -> [3]`` motion from the current state
            (:func:`task_simulator` for a real scene; any deterministic callable in tests).
        config: the noise model and the simulation stride.
        rng: the generator of the observation noise (:meth:`observe`).
    """

    def __init__(self, simulate: Simulate, config: ObserverConfig | None = None, rng: np.random.Generator | None = None):
        self.simulate = simulate
        self.config = config or ObserverConfig()
        self.rng = rng if rng is not None else np.random.default_rng(0)
        sub = np.arange(0, NUM_BINS, self.config.stride)
        self.sub = sub if sub[-1] == NUM_BINS - 1 else np.append(sub, NUM_BINS - 1)
        self.belief = Belief()

    def reset(self) -> None:
        self.belief = Belief()

    def predict(self, action: dict) -> np.ndarray:
        """``[30, 30, 3]`` the motion of every hypothesis under ``action`` from the current state
        (simulated on the sub-grid, interpolated bilinearly between its bins)."""
        sub = self.sub
        coarse = np.array([[self.simulate(action, FRICTION_GRID[i], MASS_GRID[j]) for j in sub] for i in sub])
        if len(sub) == NUM_BINS:
            return coarse
        bins = np.arange(NUM_BINS)
        # unwrap the yaw along each axis so that interpolation does not cross the +-pi seam
        coarse[..., 2] = np.unwrap(np.unwrap(coarse[..., 2], axis=0), axis=1)
        rows = np.stack([np.stack([np.interp(bins, sub, coarse[:, j, c]) for j in range(len(sub))], 1)
                         for c in range(3)], -1)  # [30, len(sub), 3]
        return np.stack([np.stack([np.interp(bins, sub, rows[i, :, c]) for i in range(NUM_BINS)], 0)
                         for c in range(3)], -1)

    def log_likelihood(self, predicted: np.ndarray, observed: np.ndarray) -> np.ndarray:
        """``[30, 30]`` log p(observed | hypothesis) up to a constant."""
        d = predicted - np.asarray(observed, np.float64)
        d[..., 2] = _wrap(d[..., 2])
        return -0.5 * ((d / self.config.scale) ** 2).sum(-1)

    def observe(self, motion: np.ndarray) -> np.ndarray:
        """The exact motion as a camera sees it: plus one draw of the observation noise."""
        return np.asarray(motion, np.float64) + self.rng.normal(size=3) * self.config.scale

    def update(self, predicted: np.ndarray, observed: np.ndarray) -> None:
        """Bayes' rule with the motions :meth:`predict` gave before the interaction."""
        self.belief.update(self.log_likelihood(predicted, observed))


def expected_information_gain(outcomes: np.ndarray, scale: np.ndarray) -> float:
    """The pairwise lower bound on I(properties; observation) (module docs) of ``[S, 3]``
    motions of ``S`` equally weighted belief samples under one action, noise std ``scale [3]``."""
    mu = np.asarray(outcomes, np.float64)
    if mu.ndim != 2 or mu.shape[0] < 1:
        raise ValueError(f"outcomes must be [S >= 1, 3], got shape {mu.shape}")
    d = mu[:, None] - mu[None]
    d[..., 2] = _wrap(d[..., 2])
    dist = ((d / np.asarray(scale)) ** 2).sum(-1) / 8.0  # Bhattacharyya distance of equal-covariance Gaussians
    m = -dist
    lse = m.max(1) + np.log(np.exp(m - m.max(1, keepdims=True)).mean(1))
    return float(max(-lse.mean(), 0.0))


def most_informative(belief: Belief, candidates: list[dict], simulate: Simulate, scale: np.ndarray,
                     rng: np.random.Generator, num_samples: int) -> tuple[int, list[float]]:
    """``(index, gains)``: the candidate action of the largest :func:`expected_information_gain`
    (the first on ties) under ``num_samples`` hypotheses drawn from ``belief``, and every gain."""
    if not candidates:
        raise ValueError("candidates must hold at least one action, got none")
    samples = belief.sample(rng, num_samples)
    gains = [expected_information_gain(np.array([simulate(a, FRICTION_GRID[f], MASS_GRID[m]) for f, m in samples]), scale)
             for a in candidates]
    return int(np.argmax(gains)), gains
