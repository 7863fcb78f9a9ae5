"""Material classification (paper 4.1, Fig. 4): a linear SVM on per-pixel features inside OpenCV
silhouettes (background subtraction of the depth), plastic / wood / metal; t-SNE figures.

:func:`materials_of_folder` scores any trained materials run folder the same way (one trained on
estimated flow, ``data_dir=data/estimated``, on its imported datasets; ``scripts/materials_accuracy.py``),
and :func:`materials_on_data` on the datasets of another ``data_dir`` (imported noisy sequences).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from omegaconf import DictConfig, OmegaConf

from densephys import keys
from densephys.experiments import Analysis, ExperimentError, RunResult, log, register_experiment
from densephys.experiments.measures import depth_silhouettes, last_step_maps
from densephys.experiments.records import _record_products, keep_product, records_dir, run_product, write_record
from densephys.experiments.tables import fmt, mean_std, paper_value
from densephys.training.folders import load_trained_model


def _material_probe(exp: DictConfig, res: RunResult, rv_too: bool, seed: int, figures: bool = True) -> dict:
    """SVM accuracies, the t-SNE embedding of ``tsne_pixels`` test pixels per representation and
    the exact-motion oracle of one trained materials run (JSON-ready: kept in its run record);
    ``figures=False``: the accuracies alone (``tsne`` empty, ``oracle`` None)."""
    from densephys.analysis.probes import MaterialClassifier, mask_to_rep_resolution, pixel_features
    from densephys.data.sequences import load_sequences
    from densephys.data.splits import dataset_path

    model = load_trained_model(res.folder)
    sets = {}
    for split, n in (("train", int(exp.train_sequences)), ("test", int(exp.test_sequences))):
        data = load_sequences(dataset_path(res.cfg, split), n)
        maps = last_step_maps(model, data)
        masks = depth_silhouettes(data.depth[:, -1])
        seg = data.segmentation[:, -1] > 0
        inter = (masks & seg).sum().item()
        union = (masks | seg).sum().item()
        sets[split] = {"maps": maps, "masks": masks, "material": data.material[:, 0].numpy(),
                       "iou": inter / max(union, 1), "sequences": len(data)}
    rng = np.random.default_rng(seed)
    out = {"silhouette_iou": {s: sets[s]["iou"] for s in sets},
           "sequences": {s: sets[s]["sequences"] for s in sets}}
    reps = [keys.R_P] + ([keys.R_V] if rv_too else [])
    tsne = {}
    for rep in reps:
        tr, te = sets["train"], sets["test"]

        def sample(s, total):
            m = s["masks"]
            avail = int(mask_to_rep_resolution(m, *s["maps"][rep].shape[-2:]).sum())
            kw = {"total": min(total, avail)} if total is not None else {"num_pixels_per_sample": 10**9}
            x, i = pixel_features(s["maps"][rep], m, rng=rng, **kw)
            return x, s["material"][i]

        xtr, ytr = sample(tr, int(exp.train_pixels))
        clf = MaterialClassifier(C=float(exp.svm_C)).fit(xtr, ytr)
        xte, yte = sample(te, int(exp.test_pixels))
        xall, yall = sample(te, None)
        out[rep] = {"accuracy": clf.accuracy(xte, yte), "accuracy_all_pixels": clf.accuracy(xall, yall),
                    "train_pixels": int(len(ytr)), "test_pixels": int(len(yte)), "all_test_pixels": int(len(yall))}
        xt, yt = sample(te, int(exp.tsne_pixels))  # drawn either way: the next representation's pixels stay the same
        if figures:
            tsne[rep] = {"xy": _tsne(xt, seed), "material": yt.astype(int).tolist()}
    labels = sets["test"]["material"]
    out["majority"] = float(np.bincount(labels[labels >= 0]).max() / max(int((labels >= 0).sum()), 1))
    return {"numbers": out, "tsne": tsne, "oracle": _material_oracle(exp, res) if figures else None}


def _tsne(x: np.ndarray, seed: int) -> list[list[float]]:
    """2-D t-SNE of the standardised features ``x`` (rounded: it is kept in the run record)."""
    from sklearn.manifold import TSNE

    if len(x) < 5:
        return []
    perp = float(min(30, max(2, (len(x) - 1) // 3)))
    emb = TSNE(n_components=2, perplexity=perp, init="pca", random_state=seed).fit_transform(
        (x - x.mean(0)) / (x.std(0) + 1e-6))
    return np.round(emb, 3).tolist()


def material_numbers(exp: DictConfig, r: RunResult) -> dict:
    """The run's materials numbers: from its run record / metrics when kept there for today's
    settings (``record_products``), else computed from its trained model and kept."""
    got = run_product(exp, r)
    if got is not None:
        log(f"material SVM {r.env} seed {r.seed}: numbers kept in its metrics / run record")
        return got
    if r.record is not None:  # the suite takes a record only with the product: this is a bug
        raise ExperimentError(f"run record {r.record} has no materials numbers for today's settings")
    t0 = time.perf_counter()
    probe = keep_product(exp, r, _material_probe(exp, r, rv_too=(r.env == "materials"), seed=r.seed))
    log(f"material SVM {r.env} seed {r.seed}: " + ", ".join(
        f"{k} {v['accuracy'] * 100:.1f}% ({v['accuracy_all_pixels'] * 100:.1f}% on {v['all_test_pixels']} px)"
        for k, v in probe["numbers"].items() if isinstance(v, dict) and "accuracy" in v)
         + f" ({time.perf_counter() - t0:.0f} s)")
    return probe


def _finished_run(folder: str | Path) -> tuple[dict, DictConfig]:
    """A finished materials run folder's metrics and config; refused by name where it is not one."""
    path = Path(folder) / "metrics.json"
    if not path.exists():
        raise FileNotFoundError(f"{folder}: no metrics.json (not a finished run folder)")
    metrics = json.loads(path.read_text())
    if metrics.get("config") is None:
        raise ExperimentError(f"{path}: no 'config' (a run trained before metrics kept it); retrain it")
    cfg = OmegaConf.create(metrics["config"])
    if cfg.env.name not in ("materials", "materials_slide"):
        raise ExperimentError(f"{folder}: env is {cfg.env.name!r}; expected 'materials' or 'materials_slide' "
                              "(the only envs with material labels)")
    return metrics, cfg


def materials_of_folder(folder: str | Path, exp: DictConfig, threads: int | None = None) -> RunResult:
    """Any trained materials run folder (exact flow, or estimated: ``data_dir=data/estimated``) with
    its materials numbers (``metrics["products"]["materials"]["value"]``), computed as the
    experiment computes them for its own runs (:func:`material_numbers`, on the datasets of the
    run's own config) or taken from its run record under ``exp.results_dir`` where that holds them
    for today's settings; the record is written, so the experiment reuses the numbers."""
    from densephys.training import thread_limits

    metrics, cfg = _finished_run(folder)
    records = records_dir(exp, str(cfg.scale.name))
    if kept := _record_products(records, cfg):
        metrics["products"] = kept
    r = RunResult(str(cfg.env.name), str(cfg.model.name), int(cfg.train.seed), Path(folder), metrics, cfg, 0.0, True)
    with thread_limits(threads if threads is not None else cfg.train.num_threads):
        material_numbers(exp, r)
    write_record(records, r)
    return r


def materials_on_data(folder: str | Path, exp: DictConfig, data_dir: str | Path, threads: int | None = None) -> dict:
    """A trained materials run scored on the datasets under another ``data_dir`` (e.g. imported noisy
    sequences, ``data/kinect``: the paper's "pre-trained in simulation" protocol): the materials
    experiment's SVM numbers (``numbers``: accuracies, majority class, silhouette IoU), fit on that
    data's train split and scored on its test split. Nothing is kept in the run's record, which
    holds the run on its own data."""
    from densephys.data.splits import dataset_path
    from densephys.training import thread_limits

    metrics, cfg = _finished_run(folder)
    cfg.data_dir = str(data_dir)  # a config of its own, read from the folder: the run's files stay as they are
    for split in ("train", "test"):
        if not (dataset_path(cfg, split) / "densephys_dataset.json").exists():
            raise FileNotFoundError(f"data_dir={data_dir}: no {split} dataset at {dataset_path(cfg, split)}")
    r = RunResult(str(cfg.env.name), str(cfg.model.name), int(cfg.train.seed), Path(folder), metrics, cfg, 0.0, True)
    with thread_limits(threads if threads is not None else cfg.train.num_threads):
        probe = _material_probe(exp, r, rv_too=(r.env == "materials"), seed=r.seed, figures=False)
    return {"folder": str(folder), "data_dir": str(data_dir), "numbers": probe["numbers"]}


def _materials_tables(exp: DictConfig, results: list[RunResult]) -> dict:
    rows_def = [("R_v", "materials", keys.R_V, "R_v (no interaction)"),
                ("R_p_slide", "materials_slide", keys.R_P, "R_p, sliding only"),
                ("R_p_slide_collide", "materials", keys.R_P, "R_p, sliding + collision")]
    per_seed: dict[str, list[dict]] = {r[0]: [] for r in rows_def}
    tsne = {}
    oracle: dict[str, dict | None] = {}
    iou, majority = [], {}
    first_seed = min(r.seed for r in results)
    for r in sorted(results, key=lambda r: r.seed):
        probe = material_numbers(exp, r)
        iou.append(probe["numbers"]["silhouette_iou"]["test"])
        majority.setdefault(r.env, probe["numbers"]["majority"])  # one per env: its test split is the seeds' own
        oracle.setdefault(r.env, probe["oracle"])  # the first seed's (the datasets are shared)
        for name, env, rep, _ in rows_def:
            if r.env == env and rep in probe["numbers"]:
                per_seed[name].append({"seed": r.seed, **probe["numbers"][rep]})
                if r.seed == first_seed:
                    tsne[name] = probe["tsne"][rep]
    paper = OmegaConf.to_container(exp.paper, resolve=True)
    rows = []
    for name, env, rep, label in rows_def:
        vals = per_seed[name]
        rows.append({"name": name, "label": label,
                     "accuracy": mean_std([v["accuracy"] for v in vals]),
                     "accuracy_all_pixels": mean_std([v["accuracy_all_pixels"] for v in vals]),
                     "all_test_pixels": int(np.mean([v["all_test_pixels"] for v in vals])) if vals else 0,
                     "paper": paper.get(name), "per_seed": vals,
                     "oracle": oracle.get(env) if rep == keys.R_P else None})
    # the R_v row's sequences (env materials) set the majority rate the no-interaction baseline is judged by
    maj = majority.get("materials", next(iter(majority.values())))
    return {"rows": rows, "silhouette_iou": mean_std(iou), "majority": maj, "majority_by_env": majority, "tsne": tsne,
            "tsne_seed": first_seed}


def _material_oracle(exp: DictConfig, res: RunResult) -> dict | None:
    """Per-sequence material accuracy of a linear SVM on the *exact* centroid motions of the
    same train / test sequences (:mod:`densephys.oracle`): what the motions allow a linear read-out."""
    from densephys.analysis.motion import oracle_probe
    from densephys.data import dataset_meta, load_dataset
    from densephys.data.splits import dataset_path

    t0 = time.perf_counter()
    if dataset_meta(dataset_path(res.cfg, "train")).get("imported"):
        log(f"material oracle {res.env}: none for {dataset_path(res.cfg, 'train')}: an imported dataset has "
            "no exact motions (its source dataset's run gives the oracle of the same sequences)")
        return None
    tr = load_dataset(dataset_path(res.cfg, "train"))[: int(exp.train_sequences)]
    te = load_dataset(dataset_path(res.cfg, "test"))[: int(exp.test_sequences)]
    out = oracle_probe(tr, te, num_train=None, C=float(exp.svm_C)).get("material")
    if out:
        log(f"material oracle {res.env}: linear SVM on exact motions {out['linear_svm_accuracy'] * 100:.1f}% "
             f"({time.perf_counter() - t0:.0f} s)")
    return out


def _materials_targets(t: dict) -> list[str]:
    rows = {r["name"]: r for r in t["rows"]}
    out = []
    sc = rows["R_p_slide_collide"]["accuracy"]["mean"]
    sl = rows["R_p_slide"]["accuracy"]["mean"] if "R_p_slide" in rows else None
    rv = rows["R_v"]["accuracy"]["mean"]
    # issue 11's targets at the cpu scale: >= 90% / 60-75% / R_v within 10 points of the majority class
    if sc is not None:
        out.append(f"- R_p (slide + collide) at least 90%: {sc * 100:.1f}%: " + ("**yes**" if sc >= 0.90 else "**no**"))
    if sl is not None:
        out.append(f"- R_p (slide only) 60-75%: {sl * 100:.1f}%: " + ("**yes**" if 0.60 <= sl <= 0.75 else "**no**"))
    maj = t.get("majority")
    if rv is not None and maj is not None:
        out.append(f"- R_v within 10 points of the majority class ({maj * 100:.1f}% of the test sequences): "
                   f"{rv * 100:.1f}%: " + ("**yes**" if abs(rv - maj) <= 0.10 else "**no**"))
    return out


def analyse(exp: DictConfig, results: list[RunResult], out_dir: Path, seeds: list[int]) -> Analysis:
    tables = _materials_tables(exp, results)
    targets = _materials_targets(tables)
    lines = [f"| representation | accuracy ({int(exp.test_pixels)} test pixels) | accuracy (all test pixels) | "
             "exact-motion oracle | paper |", "|---|---|---|---|---|"]
    for r in tables["rows"]:
        acc, acc_all = (fmt(r[k], 1, 100, len(seeds), "%") for k in ("accuracy", "accuracy_all_pixels"))
        orc = f"{r['oracle']['linear_svm_accuracy'] * 100:.1f}%" if r.get("oracle") else "–"
        lines.append(f"| {r['label']} | {acc} | {acc_all} (~{r['all_test_pixels']} px) | {orc} | "
                     f"{paper_value(r['paper'], 0)}% |")
    lines.append("| majority class of the test sequences | " + " / ".join(
        f"{v * 100:.1f}%" + (f" ({env})" if len(tables["majority_by_env"]) > 1 else "")
        for env, v in tables["majority_by_env"].items()) + " | "
                 "| – | 33.3% (chance) |")
    figures = {}
    p = _plot_tsne(out_dir, exp.name, tables)
    if p:
        figures["tsne"] = p
    tables.pop("tsne")  # the figure's points stay in the run records, not in materials.json
    notes = [f"Silhouettes by OpenCV background subtraction of the depth; IoU with the simulator's "
             f"segmentation on the test frames used: {fmt(tables['silhouette_iou'], 3)}.", "",
             "Exact-motion oracle: a linear SVM on the true centroid motions of each sequence "
             f"(`densephys.oracle`; fit on the same {int(exp.train_sequences)} train sequences, scored on the same "
             f"{int(exp.test_sequences)} test sequences, one sample per sequence): about the best a linear "
             "read-out of the motions can do with this much data.", ""]
    return Analysis(tables, targets, lines, notes, figures)


register_experiment("materials", analyse)


def _plot_tsne(folder: Path, name: str, t: dict) -> Path | None:
    from densephys.envs.properties import MATERIAL_NAMES
    from densephys.training.pictures import pyplot

    emb = t["tsne"]
    if not emb:
        return None
    plt = pyplot()
    rows = {r["name"]: r for r in t["rows"]}
    fig, axes = plt.subplots(1, len(emb), figsize=(4.2 * len(emb), 4.2), squeeze=False)
    for ax, (rep, e) in zip(axes[0], emb.items()):
        xy, y = np.asarray(e["xy"], dtype=float).reshape(-1, 2), np.asarray(e["material"])
        for k, mat in enumerate(MATERIAL_NAMES):
            sel = y[: len(xy)] == k
            ax.scatter(xy[sel, 0], xy[sel, 1], s=4, label=mat)
        acc = rows[rep]["accuracy"]
        ax.set_title(f"{rows[rep]['label']}\nSVM accuracy {fmt(acc, 1, 100, unit='%')}", fontsize=10)
        ax.set_xticks([])
        ax.set_yticks([])
    axes[0][0].legend(markerscale=3, fontsize=8)
    fig.suptitle(f"t-SNE of {len(next(iter(emb.values()))['material'])} test pixels per representation "
                 f"(seed {t['tsne_seed']})")
    fig.tight_layout()
    path = folder / f"{name}_tsne.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
