"""The paper's evaluation suite: ``python -m densephys.evaluate experiment=<name> [overrides]``.

Experiments (``conf/experiment/<name>.yaml``):

- ``decoding`` (paper 4.2, Table 1 and the D_err-per-step figure): DensePhysNet, the forward,
  inverse and Push-Net-style baselines, all trained by :mod:`densephys.train` on the same
  single-object slide + collide data; 30-way linear decoders of friction and mass on features
  of each model's representation at the last step (R_v of DensePhysNet is the no-interaction
  baseline), and after each step 0..T-1.
- ``ablation`` (Table 2): DensePhysNet trained and probed per interaction set.
- ``materials`` (4.1, Fig. 4): a linear SVM on per-pixel features inside OpenCV silhouettes
  (background subtraction of the depth), plastic / wood / metal; t-SNE figures.

One command runs a whole experiment: every ``(run, seed)`` of the experiment is a run of the
main job (``densephys.training.run``) in its own run folder (the default ``run_name``:
``<env>-<scale>/<model>-e<epochs>-s<seed>``), so finished runs are reused (also those of the
main job and of other experiments: the decoding and ablation experiments share their
slide + collide DensePhysNet runs), interrupted ones resume from their checkpoints, and the
datasets of an env are collected once. Rerunning a finished experiment only redoes the tables.

Overrides: those whose key starts with ``experiment`` configure the experiment
(``experiment.seeds=[0]``, ``experiment.results_dir=out``, ``experiment.train_missing=false``: tabulate
the finished runs only, training nothing; ``experiment.jobs=2``: train the missing runs two at a
time, each in its own process with half the cores, logging to ``<run folder>/train.log``); every other one (``scale=paper``,
``train.epochs=5``, ``workers=1``, ``logger.mode=disabled``, ``data_dir=...``, ``run_dir=...``) is
passed to every run, after the experiment's own ``run_overrides`` for that scale. ``env=``,
``model=`` and ``train.seed=`` are set by the experiment.

Outputs in ``<results_dir>/<scale>/``: ``<experiment>.md`` (tables in the paper's layout, our
mean +- standard deviation over seeds beside the paper's numbers, and a check of the issue's
targets), ``<experiment>.json`` (every per-seed number), PNG figures; the same tables and
figures in an offline wandb run in ``<run_dir>/experiments/<experiment>-<scale>/``.
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from densephys import keys
from densephys.runs import load_trained_model

__all__ = ["EXPERIMENTS", "ExperimentError", "split_overrides", "run_experiment", "main", "mean_std"]

EXPERIMENTS = ("decoding", "ablation", "materials")


class ExperimentError(ValueError):
    """A bad experiment config or command line (the message names the field and value)."""

_RESERVED = ("env", "model", "train.seed", "run_name")
PROPS = ("friction", "mass")


def _log(msg: str) -> None:
    print(f"[densephys.evaluate] {msg}", flush=True)


def _key_of(override: str) -> str:
    return override.lstrip("+~").split("=", 1)[0].strip()


def split_overrides(overrides: list[str]) -> tuple[list[str], list[str]]:
    """``(experiment overrides, run overrides)``: keys starting with ``experiment`` go first."""
    exp, runs = [], []
    for o in overrides:
        key = _key_of(o)
        if key == "experiment" or key.startswith("experiment."):
            exp.append(o)
        else:
            if key in _RESERVED:
                raise ExperimentError(f"override {o!r}: {key} is set by the experiment for each of its runs; "
                                 f"choose another experiment or edit conf/experiment/")
            runs.append(o)
    return exp, runs


def _scale_of(run_overrides: list[str]) -> str:
    """The name of the scale the runs use (``conf/config.yaml``'s default unless overridden)."""
    from hydra import compose

    return str(compose("config", overrides=list(run_overrides)).scale.name)


def mean_std(values: list[float | None]) -> dict[str, Any]:
    """Mean, sample standard deviation (ddof 1; 0 for one value) and count of the finite values."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if v.size > 1 else 0.0, "n": int(v.size)}


def _fmt(ms: dict | None, digits: int = 2, scale: float = 1.0, seeds: int | None = None, unit: str = "") -> str:
    """``mean ± std``; ``(n=k)`` added when ``k`` differs from the number of seeds asked for."""
    if not ms or ms.get("mean") is None:
        return "-"
    s = f"{ms['mean'] * scale:.{digits}f}{unit}"
    if ms["n"] > 1:
        s += f" ± {ms['std'] * scale:.{digits}f}{unit}"
    if seeds is not None and ms["n"] != seeds:
        s += f" (n={ms['n']})"
    return s


def _paper(v: Any, digits: int = 2) -> str:
    return "-" if v is None else f"{float(v):.{digits}f}"


# --------------------------------------------------------------------------------------------
# runs
# --------------------------------------------------------------------------------------------


@dataclass
class RunResult:
    env: str
    model: str
    seed: int
    folder: Path
    metrics: dict
    cfg: DictConfig
    seconds: float
    reused: bool


def _compose_run(env: str, model: str, seed: int, overrides: list[str]) -> DictConfig:
    from hydra import compose

    return compose("config", overrides=[*overrides, f"env={env}", f"model={model}", f"train.seed={seed}"])


def _finished(folder: Path, cfg: DictConfig) -> dict | None:
    """The metrics of a finished run of exactly this config (up to non-semantic keys), else None.

    A run is finished when its ``metrics.json`` and checkpoint exist, it has the requested
    epochs and a probe, and its stored config (``metrics.json``'s, or the checkpoint's for
    runs written before metrics kept it) agrees with ``cfg`` on every key that changes what it
    computes (:func:`densephys.runs.config_differences`). A run that differs only in
    ``probe.*`` is not finished: training it again re-runs the probe alone. One that differs in
    anything else raises :class:`ExperimentError` naming the keys (train would refuse to resume it).
    """
    from densephys.runs import config_differences, format_differences, load_checkpoint

    path = folder / "metrics.json"
    if not path.exists() or not (folder / "checkpoint.pt").exists():
        return None
    m = json.loads(path.read_text())
    requested = OmegaConf.to_container(cfg, resolve=True)
    stored = m.get("config") or load_checkpoint(folder / "checkpoint.pt").get("config")
    if stored is not None:
        trained = config_differences(stored, requested, ignore=("train.epochs", "probe"))
        if trained:
            raise ExperimentError(
                f"run folder {folder} holds a run of another config than this experiment asks: "
                f"{format_differences(trained)}. Delete the folder to retrain it, or give the experiment "
                "another run_dir=")
        probe = [d for d in config_differences(stored, requested) if d[0].startswith("probe.")]
        if probe:
            _log(f"{folder}: probe config changed ({format_differences(probe)}): the probe runs again")
            return None
    if int(m.get("epochs", -1)) != int(cfg.train.epochs) or not m.get("probe"):
        return None
    return m


def _train_or_reuse(env: str, model: str, seed: int, overrides: list[str], train: bool = True) -> RunResult | None:
    """The run's results: reused if finished, else trained (or None when ``train`` is False)."""
    from densephys.runs import run_folder
    from densephys.training import run

    cfg = _compose_run(env, model, seed, overrides)
    folder = run_folder(cfg)
    t0 = time.perf_counter()
    metrics = _finished(folder, cfg)
    reused = metrics is not None
    if metrics is None:
        if not train:
            return None
        metrics = run(cfg)
    return RunResult(env, model, seed, folder, metrics, cfg, time.perf_counter() - t0, reused)


def _train_in_parallel(plan: list[tuple[str, str, int]], overrides: list[str], jobs: int) -> dict:
    """Train the unfinished runs of ``plan`` in ``jobs`` processes at once (``experiment.jobs``).

    The datasets are collected first, here, one env at a time (two processes must not collect
    the same dataset); then each run is ``python -m densephys.train`` in a subprocess, with
    ``train.num_threads`` = CPU cores // jobs unless the overrides set it, its output in
    ``<run folder>/train.log``. Returns ``{(env, model, seed): log path}`` of the runs that failed
    and the set of those trained.
    """
    import os
    import subprocess
    from concurrent.futures import ThreadPoolExecutor

    from densephys.data.splits import collect_splits, dataset_path
    from densephys.runs import run_folder

    todo, collected = [], set()
    for env, model, seed in plan:
        cfg = _compose_run(env, model, seed, overrides)
        if _finished(run_folder(cfg), cfg) is not None:
            continue
        key = str(dataset_path(cfg, "train"))
        if key not in collected:
            _log(f"collecting the datasets of env {env} (if missing) before the parallel runs")
            collect_splits(cfg, progress=bool(cfg.train.progress))
            collected.add(key)
        todo.append((env, model, seed, run_folder(cfg)))
    if not todo:
        return {}, set()
    extra = [] if any(_key_of(o) == "train.num_threads" for o in overrides) else \
        [f"train.num_threads={max(1, (os.cpu_count() or 1) // jobs)}"]
    _log(f"training {len(todo)} run(s), {jobs} at a time ({extra or 'threads as given'})")

    def one(item):
        env, model, seed, folder = item
        folder.mkdir(parents=True, exist_ok=True)
        log = folder / "train.log"
        cmd = [sys.executable, "-m", "densephys.train", *overrides, *extra, f"env={env}", f"model={model}",
               f"train.seed={seed}"]
        t0 = time.perf_counter()
        _log(f"start {env}/{model}/seed {seed}: {log}")
        with open(log, "a") as f:
            rc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=dict(os.environ, HYDRA_FULL_ERROR="1")).returncode
        _log(f"end {env}/{model}/seed {seed}: exit {rc} ({time.perf_counter() - t0:.0f} s)")
        return (env, model, seed), rc, log

    with ThreadPoolExecutor(max_workers=jobs) as pool:
        done = list(pool.map(one, todo))
    return {k: log for k, rc, log in done if rc != 0}, {k for k, rc, _ in done if rc == 0}


# --------------------------------------------------------------------------------------------
# experiments
# --------------------------------------------------------------------------------------------


def _d_err(metrics: dict, rep: str, prop: str) -> float | None:
    ls = (metrics.get("probe") or {}).get("last_step", {})
    return ls.get(rep, {}).get(prop, {}).get("d_err")


def _per_step(metrics: dict, rep: str, prop: str) -> list[float] | None:
    return ((metrics.get("probe") or {}).get("per_step", {}).get(rep) or {}).get(prop)


def _motion_oracle(res: RunResult) -> dict[str, float]:
    """D_err of the run's own probe (30-way linear, same train sequences, same C) on the *exact*
    centroid motions of its datasets (:mod:`densephys.oracle`): what a linear read-out of the
    motions gets from this data, a reference for the learned representations."""
    from densephys.data import load_dataset
    from densephys.data.splits import dataset_path
    from densephys.motion import oracle_probe

    t0 = time.perf_counter()
    n = res.cfg.probe.train_sequences
    out = oracle_probe(load_dataset(dataset_path(res.cfg, "train")), load_dataset(dataset_path(res.cfg, "test")),
                       num_train=None if n is None else int(n), C=float(res.cfg.probe.C))
    d = {p: out[p]["linear_d_err"] for p in PROPS}
    _log(f"exact-motion oracle {res.env}: friction {d['friction']:.2f}, mass {d['mass']:.2f} "
         f"({time.perf_counter() - t0:.0f} s)")
    return d


def _decoding_tables(exp: DictConfig, results: list[RunResult]) -> dict:
    by_model: dict[str, list[RunResult]] = {}
    for r in results:
        by_model.setdefault(r.model, []).append(r)
    rows, numbers = [], {}
    for model, rs in by_model.items():
        numbers[model] = {p: [_d_err(r.metrics, "R_p", p) for r in rs] for p in PROPS}
        if model == "densephysnet":
            numbers["R_v"] = {p: [_d_err(r.metrics, "R_v", p) for r in rs] for p in PROPS}
    any_m = results[0].metrics["probe"]
    numbers["random"] = {p: [any_m["random"]] for p in PROPS}
    numbers["middle"] = {p: [any_m["middle"]] for p in PROPS}
    labels = {"densephysnet": "DensePhysNet (R_p)", "R_v": "R_v (no interaction)", "forward": "forward model",
              "inverse": "inverse model", "pushnet": "Push-Net-style LSTM", "random": "random",
              "middle": "predict the middle"}
    paper = OmegaConf.to_container(exp.paper, resolve=True) if exp.get("paper") else {}
    for name, vals in numbers.items():
        ms = {p: mean_std(vals[p]) for p in PROPS}
        pp = paper.get(name, [None, None])
        rows.append({"name": name, "label": labels.get(name, name), **{p: ms[p] for p in PROPS},
                     "paper": {"friction": pp[0], "mass": pp[1]}})
    oracle = _motion_oracle(results[0])
    labels["oracle"] = "exact-motion oracle (reference)"
    rows.append({"name": "oracle", "label": labels["oracle"],
                 **{p: {"mean": oracle[p], "std": 0.0, "n": 1} for p in PROPS}, "paper": {"friction": None, "mass": None}})
    # per step
    curves = {}
    for model, rs in by_model.items():
        for rep in ("R_p",) + (("R_v",) if model == "densephysnet" else ()):
            per = {p: [c for c in (_per_step(r.metrics, rep, p) for r in rs) if c] for p in PROPS}
            if per["friction"]:
                name = model if rep == "R_p" else "R_v"
                curves[name] = {p: [mean_std(list(col)) for col in zip(*per[p])] for p in PROPS}
    return {"rows": rows, "curves": curves, "labels": labels}


def _separation(a: dict, b: dict) -> str:
    """Whether mean ``a`` is below (or above) mean ``b`` by more than twice the standard error of
    the difference ``b - a`` (the gap; positive when ``a`` is lower)."""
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
    return f"gap {gap:.2f}, {verdict} ({2 * se:.2f})"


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
                               + _separation(dpn[p], rows[n][p]))
    c = t["curves"].get("densephysnet")
    if c:
        for p in PROPS:
            first, last = c[p][0]["mean"], c[p][-1]["mean"]
            out.append(f"- DensePhysNet {p} D_err falls with the interactions (step 0 -> last): "
                       f"{first:.2f} -> {last:.2f}: " + ("**yes**" if last < first else "**no**"))
    return out


def _plot_decoding(folder: Path, name: str, t: dict) -> Path | None:
    if not t["curves"]:
        return None
    from densephys.report import _plt

    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, p in zip(axes, PROPS):
        for model, c in t["curves"].items():
            mean = np.array([x["mean"] for x in c[p]])
            std = np.array([x["std"] for x in c[p]])
            steps = np.arange(len(mean))
            ax.plot(steps, mean, "o-", ms=3, label=t["labels"].get(model, model))
            ax.fill_between(steps, mean - std, mean + std, alpha=0.2)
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


def _ablation_tables(exp: DictConfig, results: list[RunResult]) -> dict:
    by_env: dict[str, list[RunResult]] = {}
    for r in results:
        by_env.setdefault(r.env, []).append(r)
    paper = OmegaConf.to_container(exp.paper, resolve=True) if exp.get("paper") else {}
    labels = {"slow_push": "slow push", "slide": "sliding", "collide": "collision",
              "slow_push_collide": "slow push + collision", "slide_collide": "sliding + collision"}
    rows = []
    for env, rs in by_env.items():
        pp = paper.get(env, [None, None])
        rows.append({"name": env, "label": labels.get(env, env),
                     **{p: mean_std([_d_err(r.metrics, "R_p", p) for r in rs]) for p in PROPS},
                     "paper": {"friction": pp[0], "mass": pp[1]}, "oracle": _motion_oracle(rs[0])})
    return {"rows": rows, "labels": labels}


def _ablation_targets(t: dict) -> list[str]:
    rows = {r["name"]: r for r in t["rows"]}
    best = rows.get("slide_collide")
    if not best:
        return []
    if len(rows) < 2:
        return ["- sliding + collision best: **not tested** (no other interaction set has a finished run)"]
    out = []
    for p in PROPS:
        better = [n for n, r in rows.items() if n != "slide_collide" and r[p]["mean"] is not None
                  and r[p]["mean"] <= best[p]["mean"]]
        out.append(f"- sliding + collision best for {p} ({best[p]['mean']:.2f}): "
                   + ("**yes**" if not better else f"**no** ({', '.join(better)} as low or lower)"))
        for n, r in rows.items():
            if n != "slide_collide" and r[p]["mean"] is not None:
                out.append(f"  - vs {t['labels'].get(n, n)} ({r[p]['mean']:.2f}): " + _separation(best[p], r[p]))
    return out


def _d_err_table(t: dict, first_col: str, seeds: int) -> list[str]:
    """The D_err table; an ``oracle`` column where the rows carry one (the ablation's, per env)."""
    col = any(r.get("oracle") for r in t["rows"])
    lines = [f"| {first_col} | friction D_err | mass D_err | paper friction | paper mass |"
             + (" exact-motion oracle (friction / mass) |" if col else ""),
             "|---|---|---|---|---|" + ("---|" if col else "")]
    for r in t["rows"]:
        n = None if r["name"] in ("random", "middle", "oracle") else seeds
        line = (f"| {r['label']} | {_fmt(r['friction'], seeds=n)} | {_fmt(r['mass'], seeds=n)} | "
                f"{_paper(r['paper']['friction'])} | {_paper(r['paper']['mass'])} |")
        if col:
            o = r.get("oracle")
            line += f" {o['friction']:.2f} / {o['mass']:.2f} |" if o else " – |"
        lines.append(line)
    return lines


# ---- materials -----------------------------------------------------------------------------


@torch.no_grad()
def last_step_maps(model, data, batch_size: int = 25) -> dict[str, torch.Tensor]:
    """R_p and R_v ``[N, C, h, w]`` at the last step of each sequence (eval mode, no flow given)."""
    from densephys.data.sequences import iterate_batches

    out: dict[str, list] = {keys.R_P: [], keys.R_V: []}
    device = next(model.parameters()).device
    model.eval()
    for idx in iterate_batches(len(data), batch_size, shuffle=False):
        with model.set_recurrent_mode(True):
            td = model(data.model_input(idx, device))
        for k in out:
            out[k].append(td.get(k)[:, -1].float().cpu())
    return {k: torch.cat(v, 0) for k, v in out.items()}


def depth_silhouettes(depth: torch.Tensor) -> torch.Tensor:
    """``[N, H, W]`` bool object masks of ``[N, 1, H, W]`` depth images (OpenCV, :mod:`densephys.silhouettes`)."""
    from densephys.silhouettes import silhouette_mask

    return torch.from_numpy(np.stack([silhouette_mask(d) for d in depth.numpy()]))


def _material_probe(exp: DictConfig, res: RunResult, rv_too: bool, seed: int) -> dict:
    """SVM accuracies (and t-SNE inputs) of one trained materials run."""
    from densephys.data.splits import dataset_path
    from densephys.data.sequences import load_sequences
    from densephys.probes import MaterialClassifier, _mask_to_rep_resolution, pixel_features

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
            avail = int(_mask_to_rep_resolution(m, *s["maps"][rep].shape[-2:]).sum())
            kw = {"total": min(total, avail)} if total is not None else {"num_pixels_per_sample": 10**9}
            x, i = pixel_features(s["maps"][rep], m, rng=rng, **kw)
            return x, s["material"][i]

        xtr, ytr = sample(tr, int(exp.train_pixels))
        clf = MaterialClassifier(C=float(exp.svm_C)).fit(xtr, ytr)
        xte, yte = sample(te, int(exp.test_pixels))
        xall, yall = sample(te, None)
        out[rep] = {"accuracy": clf.accuracy(xte, yte), "accuracy_all_pixels": clf.accuracy(xall, yall),
                    "train_pixels": int(len(ytr)), "test_pixels": int(len(yte)), "all_test_pixels": int(len(yall))}
        xt, yt = sample(te, int(exp.tsne_pixels))
        tsne[rep] = (xt, yt)
    return {"numbers": out, "tsne": tsne}


def _materials_tables(exp: DictConfig, results: list[RunResult]) -> dict:
    rows_def = [("R_v", "materials", keys.R_V, "R_v (no interaction)"),
                ("R_p_slide", "materials_slide", keys.R_P, "R_p, sliding only"),
                ("R_p_slide_collide", "materials", keys.R_P, "R_p, sliding + collision")]
    per_seed: dict[str, list[dict]] = {r[0]: [] for r in rows_def}
    tsne_inputs = {}
    iou = []
    first_seed = min(r.seed for r in results)
    for r in results:
        t0 = time.perf_counter()
        probe = _material_probe(exp, r, rv_too=(r.env == "materials"), seed=r.seed)
        _log(f"material SVM {r.env} seed {r.seed}: " + ", ".join(
            f"{k} {v['accuracy'] * 100:.1f}% ({v['accuracy_all_pixels'] * 100:.1f}% on {v['all_test_pixels']} px)"
            for k, v in probe["numbers"].items() if isinstance(v, dict) and "accuracy" in v)
             + f" ({time.perf_counter() - t0:.0f} s)")
        iou.append(probe["numbers"]["silhouette_iou"]["test"])
        for name, env, rep, _ in rows_def:
            if r.env == env and rep in probe["numbers"]:
                per_seed[name].append({"seed": r.seed, **probe["numbers"][rep]})
                if r.seed == first_seed:
                    tsne_inputs[name] = probe["tsne"][rep]
    paper = OmegaConf.to_container(exp.paper, resolve=True) if exp.get("paper") else {}
    oracle = {env: _material_oracle(exp, next(r for r in results if r.env == env))
              for env in sorted({r.env for r in results})}
    rows = []
    for name, env, rep, label in rows_def:
        vals = per_seed[name]
        rows.append({"name": name, "label": label,
                     "accuracy": mean_std([v["accuracy"] for v in vals]),
                     "accuracy_all_pixels": mean_std([v["accuracy_all_pixels"] for v in vals]),
                     "all_test_pixels": int(np.mean([v["all_test_pixels"] for v in vals])) if vals else 0,
                     "paper": paper.get(name), "per_seed": vals,
                     "oracle": oracle.get(env) if rep == keys.R_P else None})
    return {"rows": rows, "silhouette_iou": mean_std(iou), "tsne_inputs": tsne_inputs}


def _material_oracle(exp: DictConfig, res: RunResult) -> dict | None:
    """Per-sequence material accuracy of a linear SVM on the *exact* centroid motions of the
    same train / test sequences (:mod:`densephys.oracle`): what the motions allow a linear read-out."""
    from densephys.data import load_dataset
    from densephys.data.splits import dataset_path
    from densephys.motion import oracle_probe

    t0 = time.perf_counter()
    tr = load_dataset(dataset_path(res.cfg, "train"))[: int(exp.train_sequences)]
    te = load_dataset(dataset_path(res.cfg, "test"))[: int(exp.test_sequences)]
    out = oracle_probe(tr, te, num_train=None, C=float(exp.svm_C)).get("material")
    if out:
        _log(f"material oracle {res.env}: linear SVM on exact motions {out['linear_svm_accuracy'] * 100:.1f}% "
             f"({time.perf_counter() - t0:.0f} s)")
    return out


def _materials_targets(t: dict) -> list[str]:
    rows = {r["name"]: r for r in t["rows"]}
    out = []
    sc = rows["R_p_slide_collide"]["accuracy"]["mean"]
    rv = rows["R_v"]["accuracy"]["mean"]
    if sc is not None:
        out.append(f"- R_p (slide + collide) at least 85%: {sc * 100:.1f}%: " + ("**yes**" if sc >= 0.85 else "**no**"))
    if rv is not None:
        out.append(f"- R_v within 10 points of chance (33.3%): {rv * 100:.1f}%: "
                   + ("**yes**" if abs(rv - 1 / 3) <= 0.10 else "**no**"))
    return out


def _plot_tsne(folder: Path, name: str, t: dict, seed: int) -> Path | None:
    from sklearn.manifold import TSNE

    from densephys.envs.properties import MATERIAL_NAMES
    from densephys.report import _plt

    inputs = t["tsne_inputs"]
    if not inputs:
        return None
    plt = _plt()
    rows = {r["name"]: r for r in t["rows"]}
    fig, axes = plt.subplots(1, len(inputs), figsize=(4.2 * len(inputs), 4.2), squeeze=False)
    for ax, (rep, (x, y)) in zip(axes[0], inputs.items()):
        if len(x) >= 5:
            perp = float(min(30, max(2, (len(x) - 1) // 3)))
            emb = TSNE(n_components=2, perplexity=perp, init="pca", random_state=seed).fit_transform(
                (x - x.mean(0)) / (x.std(0) + 1e-6))
            for k, mat in enumerate(MATERIAL_NAMES):
                sel = y == k
                ax.scatter(emb[sel, 0], emb[sel, 1], s=4, label=mat)
        acc = rows[rep]["accuracy"]
        ax.set_title(f"{rows[rep]['label']}\nSVM accuracy {_fmt(acc, 1, 100, unit='%')}", fontsize=10)
        ax.set_xticks([])
        ax.set_yticks([])
    axes[0][0].legend(markerscale=3, fontsize=8)
    fig.suptitle(f"t-SNE of {len(next(iter(inputs.values()))[0])} test pixels per representation (seed {seed})")
    fig.tight_layout()
    path = folder / f"{name}_tsne.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------------------------
# the command
# --------------------------------------------------------------------------------------------


def run_experiment(overrides: list[str]) -> dict:
    """Run the experiment the overrides name (see the module docs); returns its results."""
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    exp_over, run_over = split_overrides(list(overrides))
    GlobalHydra.instance().clear()
    with initialize_config_module("densephys.conf", version_base="1.3"):
        exp = compose("evaluate", overrides=exp_over).experiment
        if exp.name not in EXPERIMENTS:
            raise ExperimentError(f"experiment.name {exp.name!r}: expected one of {EXPERIMENTS}")
        scale = _scale_of(run_over)
        by_scale = exp.get("run_overrides") or {}
        extra = list(by_scale.get(scale) or [])
        if by_scale and scale not in by_scale:
            _log(f"experiment.run_overrides has no entry for scale {scale!r} (only {sorted(by_scale)}): its runs "
                 f"use the scale's own sizes; add experiment.run_overrides.{scale}=[...] to change them")
        per_run = [*extra, *run_over]
        seeds = [int(s) for s in exp.seeds]
        if not seeds:
            raise ExperimentError("experiment.seeds is empty; give at least one seed, e.g. experiment.seeds=[0]")
        plan = [(r.env, r.model, s) for s in seeds for r in exp.runs]
        _log(f"experiment {exp.name} at scale {scale}: {len(exp.runs)} runs x {len(seeds)} seeds; "
             f"run overrides {per_run}")
        t_start = time.perf_counter()
        results = []
        missing = []
        train_missing = bool(exp.get("train_missing", True))
        jobs = exp.get("jobs", 1)
        if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
            raise ExperimentError(f"experiment.jobs={jobs!r}: expected a positive integer (training processes at once)")
        failed, trained = _train_in_parallel(plan, per_run, jobs) if (train_missing and jobs > 1) else ({}, set())
        for i, (env, model, seed) in enumerate(plan):
            _log(f"run {i + 1}/{len(plan)}: env={env} model={model} seed={seed}")
            if (env, model, seed) in failed:
                _log(f"run {i + 1}/{len(plan)} failed in its own process (log: {failed[env, model, seed]}): left out")
                missing.append({"env": env, "model": model, "seed": seed, "failed": str(failed[env, model, seed])})
                continue
            r = _train_or_reuse(env, model, seed, per_run, train=train_missing)
            if r is None:
                _log(f"run {i + 1}/{len(plan)} not finished and experiment.train_missing=false: left out")
                missing.append({"env": env, "model": model, "seed": seed})
                continue
            if (env, model, seed) in trained:
                r.reused = False
            _log(f"run {i + 1}/{len(plan)} {'reused' if r.reused else 'trained'}: {r.folder} ({r.seconds:.0f} s)")
            results.append(r)
        if not results:
            raise ExperimentError(f"no finished runs for experiment {exp.name} at scale {scale} "
                                  "(experiment.train_missing=false trains none)")
        cfg0 = results[0].cfg
        logger_cfg = cfg0.logger
        run_dir = Path(cfg0.run_dir)
    out_dir = Path(exp.results_dir) / scale
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    figures: dict[str, Path] = {}
    if exp.name == "decoding":
        tables = _decoding_tables(exp, results)
        targets = _decoding_targets(tables)
        lines = _d_err_table(tables, "representation", len(seeds))
        p = _plot_decoding(out_dir, exp.name, tables)
        if p:
            figures["d_err_per_step"] = p
    elif exp.name == "ablation":
        tables = _ablation_tables(exp, results)
        targets = _ablation_targets(tables)
        lines = _d_err_table(tables, "interactions", len(seeds))
    else:
        tables = _materials_tables(exp, results)
        targets = _materials_targets(tables)
        lines = [f"| representation | accuracy ({int(exp.test_pixels)} test pixels) | accuracy (all test pixels) | "
                 "exact-motion oracle | paper |", "|---|---|---|---|---|"]
        for r in tables["rows"]:
            acc, acc_all = (_fmt(r[k], 1, 100, len(seeds), "%") for k in ("accuracy", "accuracy_all_pixels"))
            orc = f"{r['oracle']['linear_svm_accuracy'] * 100:.1f}%" if r.get("oracle") else "–"
            lines.append(f"| {r['label']} | {acc} | {acc_all} (~{r['all_test_pixels']} px) | {orc} | "
                         f"{_paper(r['paper'], 0)}% |")
        lines.append("| chance | 33.3% | 33.3% | – | 33.3% |")

        p = _plot_tsne(out_dir, exp.name, tables, min(seeds))
        if p:
            figures["tsne"] = p
        tables.pop("tsne_inputs")
    analysis_s = time.perf_counter() - t0
    wall = time.perf_counter() - t_start
    train_s = sum(float(r.metrics.get("train_seconds_all_invocations") or 0) for r in results)
    runs_info = [{"env": r.env, "model": r.model, "seed": r.seed, "folder": str(r.folder), "reused": r.reused,
                  "epochs": r.metrics.get("epochs"), "train_sequences": r.metrics.get("train_sequences"),
                  "test_sequences": r.metrics.get("test_sequences"),
                  "train_seconds": r.metrics.get("train_seconds_all_invocations"),
                  "total_seconds_last_invocation": (r.metrics.get("timings_s") or {}).get("total_this_invocation"),
                  "val": r.metrics.get("val")} for r in results]
    when = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    command = "python -m densephys.evaluate " + " ".join(overrides)
    md = [f"# {exp.title}", "",
          f"`{command.strip()}` — {when}; scale `{scale}`, seeds {seeds}, run overrides `{per_run}`.",
          f"Mean ± standard deviation over {len(seeds)} training seed(s) (datasets shared); paper: simulation numbers.",
          "", *lines, ""]
    if exp.name in ("decoding", "ablation"):
        md += ["Exact-motion oracle: the same 30-way linear probe (same train sequences, same C) on the *true* "
               "centroid motions of each sequence (mean log displacement per interaction kind, their squares and "
               "products; `python -m densephys.oracle`): about what a linear read-out of the motions gets from "
               "this much data. A learned representation is not bounded by it, but rarely beats it.", ""]
    if exp.name == "materials":
        md += [f"Silhouettes by OpenCV background subtraction of the depth; IoU with the simulator's "
               f"segmentation on the test frames used: {_fmt(tables['silhouette_iou'], 3)}.", "",
               "Exact-motion oracle: a linear SVM on the true centroid motions of each sequence "
               f"(`densephys.oracle`; fit on the same {int(exp.train_sequences)} train sequences, scored on the same "
               f"{int(exp.test_sequences)} test sequences, one sample per sequence): about the best a linear "
               "read-out of the motions can do with this much data.", ""]
    if figures:
        md += [f"![{k}]({v.name})" for k, v in figures.items()] + [""]
    if missing:
        md += ["Runs not finished yet, left out of the tables (`experiment.train_missing=false`, or failed): "
               + ", ".join(f"{m['env']}/{m['model']}/seed {m['seed']}"
                           + (f" (failed, log `{m['failed']}`)" if m.get("failed") else "") for m in missing) + ".", ""]
    md += ["## Targets (issue 4)", "", *targets, "",
           "## Runs", "",
           "| env | model | seed | epochs | train seq. | train s | reused | run folder |", "|---|---|---|---|---|---|---|---|"]
    for ri in runs_info:
        md.append(f"| {ri['env']} | {ri['model']} | {ri['seed']} | {ri['epochs']} | {ri['train_sequences']} | "
                  f"{(ri['train_seconds'] or 0):.0f} | {ri['reused']} | `{ri['folder']}` |")
    md += ["", f"Wall time of this command: {wall:.0f} s (analysis {analysis_s:.0f} s); training time of the runs "
           f"(all their invocations): {train_s:.0f} s."]
    (out_dir / f"{exp.name}.md").write_text("\n".join(md) + "\n")
    result = {"experiment": exp.name, "scale": scale, "seeds": seeds, "run_overrides": per_run, "date": when,
              "command": command.strip(), "missing": missing, "tables": tables, "targets": targets, "runs": runs_info,
              "wall_seconds": wall, "figures": {k: str(v) for k, v in figures.items()}}
    (out_dir / f"{exp.name}.json").write_text(json.dumps(result, indent=2, default=_json_default))
    _log_wandb(logger_cfg, run_dir, exp, scale, result, lines, figures)
    _log(f"wrote {out_dir / (exp.name + '.md')} ({wall:.0f} s)")
    print("\n".join(lines), flush=True)
    for t in targets:
        print(t, flush=True)
    return result


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, (np.ndarray, torch.Tensor)):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _log_wandb(logger_cfg, run_dir: Path, exp, scale: str, result: dict, lines: list[str], figures: dict) -> None:
    from densephys.runlog import make_logger, new_run_id

    folder = run_dir / "experiments" / f"{exp.name}-{scale}"
    logger = make_logger(logger_cfg, folder, new_run_id(), {"experiment": OmegaConf.to_container(exp, resolve=True),
                                                             "scale": scale, "runs": result["runs"]},
                         name=f"{exp.name}-{scale}")
    try:
        header = [c.strip() for c in lines[0].strip("|").split("|")]
        rows = [[c.strip() for c in ln.strip("|").split("|")] for ln in lines[2:]]
        logger.log_table(f"{exp.name}/table", header, rows, step=0)
        if figures:
            logger.log_images({f"{exp.name}/{k}": v for k, v in figures.items()}, step=0)
        logger.summary({"targets": "\n".join(result["targets"])})
    finally:
        logger.finish()


def main(argv: list[str] | None = None) -> int:
    """``python -m densephys.evaluate experiment=<name> [overrides]``."""
    args = list(sys.argv[1:] if argv is None else argv)
    from densephys.cli import check_overrides

    if (code := check_overrides(args, __doc__)) is not None:
        return code
    try:
        run_experiment(args)
    except Exception as e:  # noqa: BLE001 - a one-line reason for config errors; a traceback otherwise
        from hydra.errors import HydraException

        from densephys.data.collect import DatasetMismatchError
        from densephys.runs import ConfigError

        if isinstance(e, (ConfigError, HydraException, ExperimentError, DatasetMismatchError)):
            print(f"error: {e}", file=sys.stderr)
            return 2
        raise
    return 0


if __name__ == "__main__":
    sys.exit(main())
