"""Compare the per-epoch probe curves of run folders (``probe.curve=true``): a markdown table per
epoch and per run (with its optimizer step: runs of one batch size compare at equal frames by it,
e.g. ``scale=cpu_long``'s epoch 1 against ``scale=cpu``'s epoch 4), the runs' final probe, the seed means per lever, and one figure.

    .venv/bin/python scripts/curves.py runs/slide_collide-cpu/densephysnet-*-e7-s* [--out FIG.png]

A run record of ``results/<scale>/runs/`` (``scripts/record_runs.py``) stands for its finished run.

A run folder's label is its name without the seed (``densephysnet-ev-e7-s1`` -> ``densephysnet-ev-e7``);
runs of one label are averaged in the seed table. Unfinished runs show the epochs they have.
"""

from __future__ import annotations

import argparse
import json
import re
from collections import defaultdict
from pathlib import Path

import numpy as np


def load(folder: Path) -> dict:
    if folder.suffix == ".json":  # a run record (scripts/record_runs.py): the finished run's metrics
        metrics = json.loads(folder.read_text())["metrics"]
        return {"val": metrics.get("val_history") or [], "metrics": metrics}
    hist = json.loads((folder / "history.json").read_text())
    metrics_path = folder / "metrics.json"
    metrics = json.loads(metrics_path.read_text()) if metrics_path.exists() else None
    return {"val": hist.get("val") or [], "metrics": metrics}


def _pair(rec: dict, field: str) -> str:
    return f"{rec['friction'][field]:.2f} / {rec['mass'][field]:.2f}"


def epoch_table(runs: dict[str, dict]) -> list[str]:
    lines = ["| run | epoch | step | train s | val EPE | R_p D_err | R_p ridge | R_p ridge, steps avg | R_m D_err | R_m ridge |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, run in runs.items():
        for h in run["val"]:
            if "probe" not in h:
                continue
            p = h["probe"]
            rm = p.get("R_m")
            lines.append(f"| {name} | {h['epoch']} | {h.get('step', '-')} | {h.get('train_seconds', 0):.0f} | {h.get('epe', float('nan')):.3f} | "
                         f"{_pair(p['R_p'], 'd_err')} | {_pair(p['R_p'], 'ridge')} | {_pair(p['R_p'], 'steps_mean_ridge')} | "
                         + (f"{_pair(rm, 'd_err')} | {_pair(rm, 'ridge')} |" if rm else "- | - |"))
    return lines


def final(run: dict) -> dict | None:
    """The final probe's figures of a finished run (all test sequences), else None."""
    m = run["metrics"]
    if m is None:
        return None
    last = m["probe"]["last_step"]["R_p"]
    out = {"epe": m["val"]["epe"], "train_s": m["timings_s"]["train"]}
    for prop in ("friction", "mass"):
        out[f"d_err_{prop}"] = last[prop]["d_err"]
        out[f"ridge_{prop}"] = last[prop]["ridge_abs_bin_error"]
        out[f"ridge_steps_{prop}"] = last[prop]["ridge_steps_mean_abs_bin_error"]
        out[f"middle_{prop}"] = last[prop]["middle"]
    return out


def final_tables(runs: dict[str, dict]) -> list[str]:
    cols = ["epe", "train_s", "d_err_friction", "d_err_mass", "ridge_friction", "ridge_mass",
            "ridge_steps_friction", "ridge_steps_mass"]
    lines = ["", "Final probe (all test sequences), per run:", "", "| run | " + " | ".join(cols) + " |",
             "|---|" + "---|" * len(cols)]
    groups: dict[str, list[dict]] = defaultdict(list)
    for name, run in runs.items():
        f = final(run)
        if f is None:
            continue
        groups[re.sub(r"-s\d+$", "", name)].append(f)
        lines.append(f"| {name} | " + " | ".join(f"{f[c]:.2f}" for c in cols) + " |")
    lines += ["", "Seed means (± SE where 2 or more seeds):", "", "| lever | seeds | " + " | ".join(cols) + " |",
              "|---|---|" + "---|" * len(cols)]
    for label, fs in groups.items():
        cells = []
        for c in cols:
            v = np.array([f[c] for f in fs])
            se = v.std(ddof=1) / np.sqrt(len(v)) if len(v) > 1 else None
            cells.append(f"{v.mean():.2f}" + (f" ± {se:.2f}" if se is not None else ""))
        lines.append(f"| {label} | {len(fs)} | " + " | ".join(cells) + " |")
    return lines


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folders", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, default=None, help="learning-curve figure (png)")
    args = ap.parse_args(argv)
    runs = {}
    for folder in args.folders:
        if folder.suffix != ".json" and not (folder / "history.json").exists():
            print(f"skipped {folder}: no history.json")
            continue
        runs[folder.stem if folder.suffix == ".json" else folder.name] = load(folder)
    print("\n".join(epoch_table(runs) + final_tables(runs)))
    if args.out is not None:
        from densephys.training.report import plot_learning_curves

        print(plot_learning_curves(args.out, {name: run["val"] for name, run in runs.items()}))


if __name__ == "__main__":
    main()
