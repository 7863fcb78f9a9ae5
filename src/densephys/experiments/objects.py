"""More objects (paper 4.4): DensePhysNet trained on scenes of 2 objects, tested with 2, 3 and 4.

Each run is the main job of env ``two_objects`` (19 interactions per sequence; the balanced-random
policy chooses the object of every interaction, and the action vector names it by its silhouette
centroid). Per object, friction and mass are decoded from the bounding-box features of its own
silhouette (segmentation slot k) in R_p at the last step; the 30-way linear decoders are fit on
the 2-object train split, both objects pooled, and applied unchanged to test scenes of novel
shapes with 2, 3 and 4 objects (collected here, ``<data_dir>/<env>-<scale>/test_<k>objects``;
the 2-object one is the run's own test split). D_err is over every (sequence, object) pair.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from omegaconf import DictConfig, OmegaConf

from densephys.experiments import Analysis, ExperimentError, RunResult, log, register_experiment
from densephys.experiments.records import keep_product, run_product
from densephys.experiments.tables import fmt, mean_std, paper_value

PROPS = ("friction", "mass")


def test_dataset(run: RunResult, objects: int) -> Path:
    """The test split of the run's env with ``objects`` objects (collected if missing)."""
    from densephys.data.collect import collect
    from densephys.data.splits import dataset_path, steps_per_sequence, task_config

    base = dataset_path(run.cfg, "test")
    if objects == int(run.cfg.env.task.num_objects):
        return base
    task = task_config(run.cfg, "test")
    from dataclasses import replace

    task = replace(task, num_objects=objects)
    path = base.parent / f"test_{objects}objects"
    return collect(path, task, steps=steps_per_sequence(run.cfg), num_sequences=int(run.cfg.scale.test_sequences),
                   seed=int(run.cfg.seed) + 10 + objects, workers=int(run.cfg.workers),
                   progress=bool(run.cfg.train.progress))


def object_features(model, data, objects: int, pool: int) -> dict:
    """R_p bounding-box features at the last step of every object: ``{"x": [N*objects, D],
    "friction_bin", "mass_bin": [N*objects]}`` (objects in slot order within each sequence)."""
    from densephys.training.validation import extract_representations

    xs, fb, mb = [], [], []
    for slot in range(objects):
        reps = extract_representations(model, data, pool=pool, slot=slot)
        xs.append(reps["R_p"][:, -1])
        fb.append(reps["friction_bin"])
        mb.append(reps["mass_bin"])
    return {"x": np.concatenate(xs), "friction_bin": np.concatenate(fb), "mass_bin": np.concatenate(mb)}


def analyse(exp: DictConfig, results: list[RunResult], out_dir: Path, seeds: list[int]) -> Analysis:
    counts = [int(k) for k in exp.counts]
    if not counts or min(counts) < 1:
        raise ExperimentError(f"experiment.counts={list(exp.counts)!r}: expected object counts >= 1")
    t_start = time.perf_counter()
    per: dict[int, dict[str, list[float]]] = {k: {p: [] for p in PROPS} for k in counts}
    for r in results:
        if r.model != "densephysnet":
            raise ExperimentError(f"the objects experiment decodes DensePhysNet runs, got model {r.model!r}")
        d_err = run_product(exp, r)
        if d_err is None:
            d_err = keep_product(exp, r, _object_d_err(r, counts))
        else:
            log(f"objects: seed {r.seed}: D_err per count kept in its metrics / run record")
        for k in counts:
            for p in PROPS:
                per[k][p].append(float(d_err[str(k)][p]))
            log(f"objects: seed {r.seed}, {k} objects: friction {per[k]['friction'][-1]:.2f}, "
                f"mass {per[k]['mass'][-1]:.2f} ({time.perf_counter() - t_start:.0f} s)")
    paper = OmegaConf.to_container(exp.paper, resolve=True)
    rows = [{"objects": k, **{p: mean_std(per[k][p]) for p in PROPS}, "per_seed": per[k],
             "paper": {"friction": (paper.get(k) or [None, None])[0], "mass": (paper.get(k) or [None, None])[1]}}
            for k in counts]
    single = _single_object_row(out_dir)
    lines = ["| objects in the scene | friction D_err (per object) | mass D_err (per object) | paper friction | paper mass |",
             "|---|---|---|---|---|"]
    for row in rows:
        lines.append(f"| {row['objects']} | {fmt(row['friction'], seeds=len(seeds))} | {fmt(row['mass'], seeds=len(seeds))} | "
                     f"{paper_value(row['paper']['friction'])} | {paper_value(row['paper']['mass'])} |")
    if single:
        lines.append(f"| 1 (decoding experiment, trained on 1) | {fmt(single['friction'])} | {fmt(single['mass'])} | 3.81 | 4.24 |")
    targets = []
    by = {row["objects"]: row for row in rows}
    base = by.get(2)
    if base:
        for k in (3, 4):
            if k in by:
                for p in PROPS:
                    gap = by[k][p]["mean"] - base[p]["mean"]
                    targets.append(f"- {k} objects, {p}: within 1.0 of the 2-object value ({by[k][p]['mean']:.2f} vs "
                                   f"{base[p]['mean']:.2f}, {gap:+.2f}): " + ("**yes**" if abs(gap) <= 1.0 else "**no**"))
        if single:
            for p in PROPS:
                gap = base[p]["mean"] - single[p]["mean"]
                targets.append(f"- 2 objects, {p}: within 1.0 of the single-object decoding row ({base[p]['mean']:.2f} vs "
                               f"{single[p]['mean']:.2f}, {gap:+.2f}): " + ("**yes**" if abs(gap) <= 1.0 else "**no**"))
    if base and all(base[p]["mean"] is not None and base[p]["mean"] > 7.5 for p in PROPS):
        targets.append("- (these 'within 1.0' checks are vacuous here: the 2-object D_err is worse than predicting the "
                       "middle bin, 7.5, so there is no information for more objects to lose)")
    figures = {"objects": _plot(out_dir, exp.name, rows, single)}
    tables = {"rows": rows, "single_object": single, "seconds": time.perf_counter() - t_start}
    notes = ["D_err (30 bins) of each object's friction and mass, decoded from the bounding-box features of its own "
             "silhouette in R_p at the last of the sequence's steps, with decoders fit on the 2-object train split; "
             "mean ± std over training seeds. The 1-object row is the decoding experiment's DensePhysNet (trained on "
             "single objects), for reference.", ""]
    return Analysis(tables, targets, lines, notes, figures)


def _object_d_err(r: RunResult, counts: list[int]) -> dict[str, dict[str, float]]:
    """``{str(count): {property: D_err per object}}`` of run ``r``: decoders fit on its own 2-object
    train split (both objects pooled), scored on test scenes of each count."""
    import torch

    from densephys.analysis.probes import fit_property_decoders
    from densephys.data.sequences import load_sequences
    from densephys.data.splits import dataset_path
    from densephys.training.folders import load_trained_model

    trained = int(r.cfg.env.task.num_objects)
    model = load_trained_model(r.folder)
    pool = int(r.cfg.probe.pool)
    n = r.cfg.probe.train_sequences
    train = load_sequences(dataset_path(r.cfg, "train"), max_sequences=None if n is None else int(n))
    tr = object_features(model, train, trained, pool)
    decoders = fit_property_decoders(tr["x"], {p: tr[f"{p}_bin"] for p in PROPS},
                                     C=float(r.cfg.probe.C), workers=torch.get_num_threads())
    out = {}
    for k in counts:
        te = object_features(model, load_sequences(test_dataset(r, k)), k, pool)
        out[str(k)] = {p: float(decoders[p].evaluate(te["x"], te[f"{p}_bin"])["d_err"]) for p in PROPS}
    return out


def _single_object_row(out_dir: Path) -> dict | None:
    import json

    path = out_dir / "decoding.json"
    if not path.exists():
        return None
    rows = {r["name"]: r for r in json.loads(path.read_text())["tables"]["rows"]}
    r = rows.get("densephysnet")
    return {p: r[p] for p in PROPS} if r else None


def _plot(out_dir: Path, name: str, rows: list[dict], single: dict | None) -> Path:
    from densephys.training.pictures import pyplot

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    ks = [r["objects"] for r in rows]
    for p, c in zip(PROPS, ("C0", "C1")):
        m = np.array([r[p]["mean"] for r in rows], dtype=float)
        s = np.array([r[p]["std"] or 0.0 for r in rows], dtype=float)
        ax.errorbar(ks, m, yerr=s, fmt="o-", color=c, capsize=3, label=f"{p} (ours)")
        pp = [r["paper"][p] for r in rows]
        if all(v is not None for v in pp):
            ax.plot(ks, pp, "s--", color=c, alpha=0.6, label=f"{p} (paper)")
        if single:
            ax.axhline(single[p]["mean"], color=c, ls=":", lw=1, label=f"{p}, 1 object (decoding)")
    ax.axhline(10.0, color="k", ls=":", lw=1, label="random")
    ax.set_xlabel("objects in the test scene (trained on 2)")
    ax.set_ylabel("D_err per object (bins)")
    ax.set_xticks(ks)
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path = out_dir / f"{name}.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


register_experiment("objects", analyse)
