"""The real-data path's training rows (issue 37): DensePhysNet trained on flow estimated from the
depth images against the same network trained on the simulator's exact flow, per seed, and any
trained run scored on imported (noisy) sequences. Reads run records or run folders and the JSON
files of ``python -m densephys.sim2real score=...``; writes ``<out>.md`` and ``<out>.json``.

    .venv/bin/python scripts/real_path_training.py \\
        --exact results/cpu/runs/slide_collide-cpu/densephysnet-e7-s{0,1,2}.json \\
        --estimated results/cpu/runs/slide_collide-cpu/densephysnet-estflow-e7-s{0,1,2}.json \\
        --scores results/cpu/real_path_scores/*.json --out results/cpu/real_path_training

``--exact`` and ``--estimated`` pair by position (the same seed). A run's R_p D_err is its own final
probe (fit and scored on its own dataset's splits: the exact or the imported one, with the same
sequences and labels); its EPE is against its own dataset's flow target.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

PROPS = ("friction", "mass")


def _metrics(path: Path) -> dict:
    """A run record's or a run folder's final metrics."""
    if path.suffix == ".json":
        return json.loads(path.read_text())["metrics"]
    return json.loads((path / "metrics.json").read_text())


def _probe(probe: dict, rep: str = "R_p") -> dict[str, float]:
    row = probe["last_step"][rep]
    return {f"{p}_{k}": float(row[p][field]) for p in PROPS
            for k, field in (("d_err", "d_err"), ("ridge", "ridge_abs_bin_error"))}


def _row(m: dict) -> dict:
    return {"run": m["run_name"], "seed": int(m["config"]["train"]["seed"]), "epe": float(m["val"]["epe"]),
            "zero_flow_epe": float(m["val"]["zero_flow_epe"]), **_probe(m["probe"])}


def _mean_sd(rows: list[dict], key: str) -> tuple[float, float]:
    v = np.array([r[key] for r in rows], np.float64)
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0


def compare(exact: list[dict], estimated: list[dict]) -> dict:
    """Per-seed rows, means ± std, and the paired gap (estimated - exact) ± SE with the target."""
    if len(exact) != len(estimated):
        raise SystemExit(f"--exact has {len(exact)} runs and --estimated {len(estimated)}: they pair by seed")
    for a, b in zip(exact, estimated):
        if a["seed"] != b["seed"]:
            raise SystemExit(f"runs pair by seed: {a['run']} (seed {a['seed']}) against {b['run']} (seed {b['seed']})")
    keys = ["epe"] + [f"{p}_{k}" for p in PROPS for k in ("d_err", "ridge")]
    gap = {}
    for k in keys:
        d = np.array([b[k] - a[k] for a, b in zip(exact, estimated)], np.float64)
        gap[k] = {"mean": float(d.mean()), "se": float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else None}
    within = {p: abs(gap[f"{p}_d_err"]["mean"]) <= 1.0 for p in PROPS}
    return {"exact": exact, "estimated": estimated, "gap": gap,
            "mean": {name: {k: _mean_sd(rows, k) for k in keys} for name, rows in (("exact", exact), ("estimated", estimated))},
            "target_within_1_bin": within}


def _score_row(path: Path) -> dict:
    s = json.loads(path.read_text())
    return {"file": str(path), "run": s["run"], "train": s["train"], "test": s["test"], "epe": float(s["val"]["epe"]),
            "zero_flow_epe": float(s["val"]["zero_flow_epe"]), **_probe(s["probe"])}


def _lines(c: dict | None, scores: list[dict], argv: str) -> list[str]:
    out = ["# The real-data path: training on estimated flow, and scoring on imported noisy sequences", "",
           f"`.venv/bin/python scripts/real_path_training.py {argv}`", ""]
    if c is not None:
        n = len(c["exact"])
        out += [f"DensePhysNet (cpu default) trained on the simulator's exact flow and on the flow estimated from the "
                f"exported depth (rigid per-object fit, `data/estimated`), {n} seed(s). R_p D_err friction / mass "
                "(the run's own final probe), ridge read-out, validation EPE against the run's own flow target.", "",
                "| flow in training | seed | val EPE (px) | R_p D_err | R_p ridge |", "|---|---|---|---|---|"]
        for name in ("exact", "estimated"):
            for r in c[name]:
                out.append(f"| {name} | {r['seed']} | {r['epe']:.2f} | {r['friction_d_err']:.2f} / {r['mass_d_err']:.2f} | "
                           f"{r['friction_ridge']:.2f} / {r['mass_ridge']:.2f} |")
            m = c["mean"][name]
            out.append(f"| {name}, mean ± std | | {m['epe'][0]:.2f} ± {m['epe'][1]:.2f} | "
                       f"{m['friction_d_err'][0]:.2f} ± {m['friction_d_err'][1]:.2f} / {m['mass_d_err'][0]:.2f} ± "
                       f"{m['mass_d_err'][1]:.2f} | {m['friction_ridge'][0]:.2f} / {m['mass_ridge'][0]:.2f} |")
        g = c["gap"]
        se = lambda k: "" if g[k]["se"] is None else f" ± {g[k]['se']:.2f}"  # noqa: E731
        out += ["", f"Paired gap, estimated - exact (mean ± SE over seeds): R_p D_err friction "
                f"{g['friction_d_err']['mean']:+.2f}{se('friction_d_err')}, mass {g['mass_d_err']['mean']:+.2f}"
                f"{se('mass_d_err')}; ridge {g['friction_ridge']['mean']:+.2f} / {g['mass_ridge']['mean']:+.2f}.", "",
                f"Target (R_p D_err within 1 bin; {n} seed(s)): " + ", ".join(
                    f"{p} {'met' if c['target_within_1_bin'][p] else 'missed'}" for p in PROPS) + ".", ""]
    if scores:
        out += ["Trained runs scored on other datasets (`python -m densephys.sim2real score=<run> train=... test=...`): "
                "the probe fit on `train`, scored and the flow error measured on `test` (against that dataset's flow).", "",
                "| run | scored on (test) | EPE (px) | zero flow | R_p D_err | R_p ridge |", "|---|---|---|---|---|---|"]
        for s in scores:
            out.append(f"| `{s['run']}` | `{s['test']}` | {s['epe']:.2f} | {s['zero_flow_epe']:.2f} | "
                       f"{s['friction_d_err']:.2f} / {s['mass_d_err']:.2f} | {s['friction_ridge']:.2f} / {s['mass_ridge']:.2f} |")
        out.append("")
    return out


def main(argv: list[str] | None = None) -> int:
    import sys

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--exact", nargs="*", type=Path, default=[])
    ap.add_argument("--estimated", nargs="*", type=Path, default=[])
    ap.add_argument("--scores", nargs="*", type=Path, default=[])
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    for p in a.exact + a.estimated + a.scores:
        if not p.exists():
            ap.error(f"{p}: no such run record, run folder or score file")
    c = compare([_row(_metrics(p)) for p in a.exact], [_row(_metrics(p)) for p in a.estimated]) if a.exact else None
    scores = [_score_row(p) for p in a.scores]
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.with_suffix(".json").write_text(json.dumps({"comparison": c, "scores": scores}, indent=1))
    shown = " ".join(sys.argv[1:]) if argv is None else " ".join(argv)
    a.out.with_suffix(".md").write_text("\n".join(_lines(c, scores, shown)))
    print("\n".join(_lines(c, scores, shown)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
