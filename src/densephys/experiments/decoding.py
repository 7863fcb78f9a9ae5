"""Property decoding (paper 4.2, Table 1 and the D_err-per-step figure).

DensePhysNet, the forward, inverse and Push-Net-style baselines, all trained on the same
single-object slide + collide data; 30-way linear decoders of friction and mass on features of
each model's representation at the last step (R_v of DensePhysNet is the no-interaction
baseline), and after each step 0..T-1; the exact-motion oracle beside them.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from omegaconf import DictConfig, OmegaConf

from densephys.experiments import Analysis, RunResult, register_experiment
from densephys.experiments.measures import motion_oracle
from densephys.experiments.tables import PROPS, d_err_of, d_err_table, mean_std, per_step_of, ridge_of, separation


def _decoding_tables(exp: DictConfig, results: list[RunResult]) -> dict:
    by_model: dict[str, list[RunResult]] = {}
    for r in results:
        by_model.setdefault(r.model, []).append(r)
    rows, numbers, ridge = [], {}, {}
    for model, rs in by_model.items():
        for name, rep in ((model, "R_p"),) + ((("R_v", "R_v"),) if model == "densephysnet" else ()):
            numbers[name] = {p: [d_err_of(r.metrics, rep, p) for r in rs] for p in PROPS}
            ridge[name] = {p: [ridge_of(r.metrics, rep, p) for r in rs] for p in PROPS}
    any_m = results[0].metrics["probe"]
    numbers["random"] = {p: [any_m["random"]] for p in PROPS}
    numbers["middle"] = {p: [any_m["middle"]] for p in PROPS}
    # a constant guess of the middle bin, scored on the test labels as the ridge read-out is
    ridge["middle"] = {p: [any_m["last_step"]["R_p"][p].get("middle")] for p in PROPS}
    labels = {"densephysnet": "DensePhysNet (R_p)", "R_v": "R_v (no interaction)", "forward": "forward model",
              "inverse": "inverse model", "pushnet": "Push-Net-style LSTM", "random": "random",
              "middle": "predict the middle"}
    paper = OmegaConf.to_container(exp.paper, resolve=True)
    for name, vals in numbers.items():
        ms = {p: mean_std(vals[p]) for p in PROPS}
        pp = paper.get(name, [None, None])
        rows.append({"name": name, "label": labels.get(name, name), **{p: ms[p] for p in PROPS},
                     "paper": {"friction": pp[0], "mass": pp[1]},
                     **({"ridge": {p: mean_std(ridge[name][p]) for p in PROPS}} if name in ridge else {})})
    oracle = motion_oracle(results[0])
    labels["oracle"] = "exact-motion oracle (reference)"
    rows.append({"name": "oracle", "label": labels["oracle"],
                 **{p: {"mean": oracle[p], "std": 0.0, "n": 1} for p in PROPS}, "paper": {"friction": None, "mass": None}})
    # per step
    curves = {}
    for model, rs in by_model.items():
        for rep in ("R_p",) + (("R_v",) if model == "densephysnet" else ()):
            per = {p: [c for c in (per_step_of(r.metrics, rep, p) for r in rs) if c] for p in PROPS}
            if per["friction"]:
                name = model if rep == "R_p" else "R_v"
                curves[name] = {p: [mean_std(list(col)) for col in zip(*per[p])] for p in PROPS}
    return {"rows": rows, "curves": curves, "labels": labels}


def _decoding_targets(t: dict) -> list[str]:
    rows = {r["name"]: r for r in t["rows"]}
    out = []
    dpn = rows.get("densephysnet")
    if dpn:
        for p in PROPS:
            others = {n: r[p]["mean"] for n, r in rows.items()
                      if n in ("forward", "inverse", "pushnet", "R_v", "random", "middle") and r[p]["mean"] is not None}
            worse = [n for n, v in others.items() if v <= dpn[p]["mean"]]
            out.append(f"- DensePhysNet {p} D_err {dpn[p]['mean']:.2f} below every baseline: "
                       + ("**yes**" if not worse else f"**no** (not below {', '.join(worse)})"))
            for n in ("forward", "inverse", "pushnet"):
                if n in rows and rows[n][p]["mean"] is not None:
                    out.append(f"  - vs {t['labels'].get(n, n)} ({rows[n][p]['mean']:.2f}): "
                               + separation(dpn[p], rows[n][p]))
    c = t["curves"].get("densephysnet")
    if c:
        for p in PROPS:
            first, last = c[p][0]["mean"], c[p][-1]["mean"]
            out.append(f"- DensePhysNet {p} D_err falls with the interactions by more than 1 bin (step 0 -> last): "
                       f"{first:.2f} -> {last:.2f}: " + ("**yes**" if last < first - 1.0 else "**no**"))
    return out


def _plot_decoding(folder: Path, name: str, t: dict) -> Path | None:
    if not t["curves"]:
        return None
    from densephys.training.pictures import pyplot

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, p in zip(axes, PROPS):
        for model, c in t["curves"].items():
            mean = np.array([x["mean"] for x in c[p]])
            std = np.array([x["std"] for x in c[p]])
            steps = np.arange(len(mean))
            ax.plot(steps, mean, "o-", ms=3, label=t["labels"].get(model, model))
            ax.fill_between(steps, mean - std, mean + std, alpha=0.2)
        floor = t.get("ideal_observer")
        if floor:  # k interactions -> step k - 1
            ax.plot(np.arange(len(floor[p])), floor[p], "s-", ms=3, color="grey", lw=1,
                    label=f"ideal observer, random actions ({floor['objects']} other objects)")
        row = {r["name"]: r for r in t["rows"]}
        for base, style in (("random", "k:"), ("middle", "k--")):
            if base in row and row[base][p]["mean"] is not None:
                ax.axhline(row[base][p]["mean"], color="k", ls=style[1:], lw=1, label=t["labels"][base])
        ax.set_xlabel("interaction step")
        ax.set_ylabel("D_err (bins)")
        ax.set_title(f"{p}: D_err after each step (mean ± std over seeds)")
        ax.set_ylim(bottom=0)
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    path = folder / f"{name}_d_err_per_step.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


RIDGE_NOTE = ["Ridge read-out: a ridge regression of the bin index on the same features (penalty by "
              "leave-one-out), mean |bin error| on the test split; on the predict-the-middle row (where a "
              "table has one), the constant middle guess on the same labels. Not the paper's metric: the 30-way classifier's D_err stays above "
              "predict-the-middle until the features separate the bins, while this falls below it as soon as they "
              "carry some of the property.", ""]

ORACLE_NOTE = ["Exact-motion oracle: the same 30-way linear probe (same train sequences, same C) on the *true* "
               "centroid motions of each sequence (mean log displacement per interaction kind, their squares and "
               "products; `python -m densephys.oracle`): about what a linear read-out of the motions gets from "
               "this much data. A learned representation is not bounded by it, but rarely beats it.", ""]


def ideal_observer_floor(out_dir: Path) -> dict | None:
    """The ideal observer's D_err after 1, 2, ... random interactions (friction, mass), from
    ``<out_dir>/exploration.json`` (``experiment=exploration``, or the stand-alone table it
    replaced), if it is there: the per-step floor of the decoding figure."""
    path = Path(out_dir) / "exploration.json"
    if not path.exists():
        return None
    table = json.loads(path.read_text())
    table = table.get("tables", table)  # the suite's format nests the rows under "tables"
    curve = table["rows"]["random"]["d_err_mean"][1:]  # [k = 1..steps][friction, mass]
    return {"friction": [c[0] for c in curve], "mass": [c[1] for c in curve], "objects": table["trials"]}


def analyse(exp: DictConfig, results: list[RunResult], out_dir: Path, seeds: list[int]) -> Analysis:
    tables = _decoding_tables(exp, results)
    floor = ideal_observer_floor(out_dir)
    if floor:
        tables["ideal_observer"] = floor
    figures = {}
    p = _plot_decoding(out_dir, exp.name, tables)
    if p:
        figures["d_err_per_step"] = p
    return Analysis(tables, _decoding_targets(tables), d_err_table(tables, "representation", len(seeds)),
                    list(ORACLE_NOTE) + list(RIDGE_NOTE), figures)


register_experiment("decoding", analyse)
