"""The numbers and formats of the experiments' tables: means over seeds, ``mean ± std`` cells,
the D_err table, the probe's numbers of a run's metrics, the separation of two means.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["PROPS", "mean_std", "fmt", "paper_value", "separation", "d_err_table", "d_err_of", "ridge_of",
           "per_step_of"]

PROPS = ("friction", "mass")


def mean_std(values: list[float | None]) -> dict[str, Any]:
    """Mean, sample standard deviation (ddof 1; 0 for one value) and count of the finite values."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if v.size > 1 else 0.0, "n": int(v.size)}


def fmt(ms: dict | None, digits: int = 2, scale: float = 1.0, seeds: int | None = None, unit: str = "") -> str:
    """``mean ± std``; ``(n=k)`` added when ``k`` differs from the number of seeds asked for."""
    if not ms or ms.get("mean") is None:
        return "-"
    s = f"{ms['mean'] * scale:.{digits}f}{unit}"
    if ms["n"] > 1:
        s += f" ± {ms['std'] * scale:.{digits}f}{unit}"
    if seeds is not None and ms["n"] != seeds:
        s += f" (n={ms['n']})"
    return s


def paper_value(v: Any, digits: int = 2) -> str:
    return "-" if v is None else f"{float(v):.{digits}f}"


def separation(a: dict, b: dict, digits: int = 2) -> str:
    """Whether mean ``a`` is below (or above) mean ``b`` by more than twice the standard error of
    the difference ``b - a`` (the gap; positive when ``a`` is lower), printed with ``digits``."""
    if a["n"] < 2 or b["n"] < 2:
        return "spread unknown (fewer than 2 seeds)"
    se = math.sqrt(a["std"] ** 2 / a["n"] + b["std"] ** 2 / b["n"])
    gap = b["mean"] - a["mean"]
    if gap > 2 * se:
        verdict = "below by more than 2 standard errors"
    elif gap < -2 * se:
        verdict = "above by more than 2 standard errors"
    else:
        verdict = "within 2 standard errors"
    return f"gap {gap:.{digits}f}, {verdict} ({2 * se:.{digits}f})"


def d_err_table(t: dict, first_col: str, seeds: int) -> list[str]:
    """The D_err table; a ridge column where rows carry ``ridge`` (the probe's ridge read-out of
    the same features, mean |bin error|), an ``oracle`` column where they carry one (the
    ablation's, per env)."""
    ridge = any(r.get("ridge") for r in t["rows"])
    col = any(r.get("oracle") for r in t["rows"])
    lines = [f"| {first_col} | friction D_err | mass D_err | paper friction | paper mass |"
             + (" ridge read-out, mean abs. bin error (friction / mass) |" if ridge else "")
             + (" exact-motion oracle (friction / mass) |" if col else ""),
             "|---|---|---|---|---|" + ("---|" if ridge else "") + ("---|" if col else "")]
    for r in t["rows"]:
        n = None if r["name"] in ("random", "middle", "oracle") else seeds
        line = (f"| {r['label']} | {fmt(r['friction'], seeds=n)} | {fmt(r['mass'], seeds=n)} | "
                f"{paper_value(r['paper']['friction'])} | {paper_value(r['paper']['mass'])} |")
        if ridge:
            g = r.get("ridge")
            line += (f" {fmt(g['friction'], seeds=n)} / {fmt(g['mass'], seeds=n)} |"
                     if g and g["friction"]["mean"] is not None else " – |")
        if col:
            o = r.get("oracle")
            line += f" {o['friction']:.2f} / {o['mass']:.2f} |" if o else " – |"
        lines.append(line)
    return lines


def d_err_of(metrics: dict, rep: str, prop: str) -> float | None:
    ls = (metrics.get("probe") or {}).get("last_step", {})
    return ls.get(rep, {}).get(prop, {}).get("d_err")


def ridge_of(metrics: dict, rep: str, prop: str) -> float | None:
    """The probe's ridge read-out of the same last-step features, mean |bin error|
    (:func:`densephys.analysis.probes.ridge_bin_error`), or None for a run probed before it existed."""
    ls = (metrics.get("probe") or {}).get("last_step", {})
    return ls.get(rep, {}).get(prop, {}).get("ridge_abs_bin_error")


def per_step_of(metrics: dict, rep: str, prop: str) -> list[float] | None:
    return ((metrics.get("probe") or {}).get("per_step", {}).get(rep) or {}).get(prop)
