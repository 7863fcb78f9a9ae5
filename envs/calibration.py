"""Measure what the task's interactions reveal: launch speeds, distances and their slopes.

The physics checks behind the task's defaults (and their tests), run directly on a
:class:`~densephys.envs.task.DensePhysTask` without rendering: every trial puts one object of a
given shape, mass and friction at the workspace centre with a random yaw, runs one interaction
and records

- ``launch``: for a slide, the object's speed along the push when the pusher stops
  (``task.last_release``); for a collision, NaN;
- ``distance``: how far its centroid moved (m), and for a slide ``free``: how far it slid after
  the pusher stopped;
- ``tipped``: whether it ended off its base.

:func:`summarise` turns the trials into the numbers the task must meet: the launch speed's
coefficient of variation and its trend with friction, the slope of log free-slide distance on
log friction at a known launch (v^2 / (2 mu g) says -1), the slope of log collision distance on
log mass at fixed friction (an elastic hit of a light striker says about -2 m / (m_s + m)), the
mean collision distance. ``python -m densephys.bench physics`` prints them.
"""

from __future__ import annotations

import math

import numpy as np

from densephys import actions as A

__all__ = ["run_trials", "summarise"]


def run_trials(task, kind: str, shape_ids, frictions, masses, speed: int = 3, seed: int = 0) -> list[dict]:
    """One trial per (shape, friction, mass) of ``kind`` (``slide`` at speed index ``speed``, or
    ``collide`` from a random side); the push direction (or side) and the yaw are random."""
    if kind not in ("slide", "collide"):
        raise ValueError(f"kind must be 'slide' or 'collide', got {kind!r}")
    if task.cfg.num_objects != 1:
        raise ValueError(f"calibration needs a one-object task, got num_objects={task.cfg.num_objects}")
    rng = np.random.default_rng(seed)
    rows = []
    for k in shape_ids:
        task.reset(seed=int(k), options={"shape_ids": [int(k)]})
        body = task._obj_body(0)
        for mu in frictions:
            for m in masses:
                task.set_object_pose(0, (0.0, 0.0), rng.uniform(0, 2 * math.pi))
                task.set_properties(0, mass=float(m), friction=float(mu))
                p0 = np.asarray(body.entity_pose.p, dtype=np.float64).copy()
                if kind == "slide":
                    a = dict(type=A.SLIDE, object=0, direction=int(rng.integers(A.NUM_DIRECTIONS)), speed=speed, side=0)
                else:
                    a = dict(type=A.COLLIDE, object=0, direction=0, speed=0, side=int(rng.integers(A.NUM_SIDES)))
                task.last_release = None
                task.run_interaction(a)
                p1 = np.asarray(body.entity_pose.p, dtype=np.float64)
                rel = task.last_release if kind == "slide" else None
                rows.append(dict(kind=kind, shape_id=int(k), family=task.shapes[int(k)].family, friction=float(mu),
                                 mass=float(m), launch=rel["speed"] if rel else math.nan,
                                 free=float(np.linalg.norm(p1[:2] - rel["position"][:2])) if rel else math.nan,
                                 distance=float(np.linalg.norm(p1[:2] - p0[:2])), tipped=bool(p1[2] > 0.005)))
    return rows


def _slope(x: np.ndarray, y: np.ndarray) -> float:
    if np.ptp(x) == 0:
        return math.nan
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def summarise(rows: list[dict]) -> dict:
    """The figures of merit of a list of trials of one kind (module docs)."""
    kinds = {r["kind"] for r in rows}
    if len(kinds) != 1:
        raise ValueError(f"summarise takes trials of one kind, got {sorted(kinds)}")
    kind = kinds.pop()
    g = lambda key: np.array([r[key] for r in rows], dtype=np.float64)  # noqa: E731
    d, mu, m = np.maximum(g("distance"), 1e-5), g("friction"), g("mass")
    out = {"kind": kind, "trials": len(rows), "distance_mean": float(d.mean()), "distance_min": float(d.min()),
           "tipped": float(g("tipped").mean()),
           "sd_log_distance": float(np.std(np.log(d) - np.c_[np.ones_like(mu), np.log(mu), np.log(m)]
                                           @ np.linalg.lstsq(np.c_[np.ones_like(mu), np.log(mu), np.log(m)],
                                                             np.log(d), rcond=None)[0]))}
    if kind == "slide":
        v, free = g("launch"), np.maximum(g("free"), 1e-5)
        out["launch_mean"] = float(v.mean())
        out["launch_cv"] = float(v.std() / v.mean())
        out["launch_slope_friction"] = _slope(mu, np.maximum(v, 1e-5))
        # known launch: log(free) - 2 log(v) against log(mu); v^2 / (2 mu g) gives -1
        out["free_slope_friction"] = _slope(mu, free / np.maximum(v, 1e-5) ** 2)
        out["free_to_theory"] = float(np.median(free / (v * v / (2 * mu * 9.81))))
        out["launch_by_family"] = {f: float(np.mean([r["launch"] for r in rows if r["family"] == f]))
                                   for f in sorted({r["family"] for r in rows})}
    else:
        per_mu = [_slope(m[mu == x], d[mu == x]) for x in np.unique(mu)]
        out["slope_mass_fixed_friction"] = float(np.mean(per_mu))
        out["slope_friction"] = _slope(mu, d)
    return out
