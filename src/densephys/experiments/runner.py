"""The experiment runner: plans the (run, seed) pairs of an experiment, trains or reuses them,
hands them to the experiment's module for its tables, and writes the results.

The paper's evaluation suite: ``python -m densephys.evaluate experiment=<name> [overrides]``.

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

Run records: every finished run an experiment uses leaves a copy of its ``metrics.json`` (its
config, validation and probe numbers; ~10 kB) in ``<results_dir>/<scale>/runs/<run_name>.json``,
which lies in git beside the tables. Experiments whose tables need only those numbers (decoding
and ablation: ``use_records: true`` in their config) take a run from its record when its folder
is gone (a new machine, a cleaned ``runs/``) and the record's config equals the one asked for on
every semantic key, probe included; such runs are marked ``record`` in the tables' run list.
So such a suite advances across machines: train some seeds on one, the rest on another.
An experiment whose tables need numbers computed from the trained model (materials: SVM
accuracies on pixel features; novel task: per-trial errors; more objects: D_err per count) keeps
them in the record too, as a *product*
(``record_products``: the experiment config keys those numbers depend on; :func:`run_product`,
:func:`keep_product`); a record is then used only when it holds the product for the same values
of those keys.

Outputs in ``<results_dir>/<scale>/``: ``<experiment>.md`` (tables in the paper's layout, our
mean +- standard deviation over seeds beside the paper's numbers, and a check of the issue's
targets), ``<experiment>.json`` (every per-seed number), PNG figures; the same tables and
figures in an offline wandb run in ``<run_dir>/experiments/<experiment>-<scale>/``.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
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
from densephys.experiments import get_experiment

__all__ = ["ExperimentError", "RunResult", "split_overrides", "run_experiment", "mean_std", "fmt", "paper_value",
           "d_err_of", "ridge_of", "per_step_of", "motion_oracle", "separation", "d_err_table", "last_step_maps",
           "depth_silhouettes", "PROPS", "log", "TrialCache", "trial_cache", "read_record", "write_record",
           "record_path", "records_dir", "product_key", "run_product", "keep_product"]


class ExperimentError(ValueError):
    """A bad experiment config or command line (the message names the field and value)."""


_RESERVED = ("env", "model", "train.seed", "run_name")


PROPS = ("friction", "mass")


def log(msg: str) -> None:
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
    from densephys.compose import compose

    return str(compose("config", run_overrides).scale.name)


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
    record: Path | None = None  # the run record the metrics came from (its folder is gone), else None


def _code_hash() -> str:
    """SHA-1 of the package's Python sources: a cached trial is reused only by the same code."""
    import importlib

    files = set()
    for pkg in ("densephys", "densephys.envs", "densephys.policies"):  # three folders in an editable install
        root = Path(importlib.import_module(pkg).__file__).resolve().parent
        files |= {(pkg, f.relative_to(root).as_posix(), f) for f in root.rglob("*.py")}
    h = hashlib.sha1()
    for pkg, rel, f in sorted(files):
        h.update(f"{pkg}:{rel}".encode())
        h.update(f.read_bytes())
    return h.hexdigest()


class TrialCache:
    """Per-trial records of a long evaluation (planning, the novel task), kept in a file so that a
    stopped evaluation resumes at its first missing trial and a repeated one (the suite run again)
    redoes only its tables.

    Records are reused only when ``key`` (the settings, the runs' folders, ids and steps, and the
    package's code hash) equals the one they were written with; otherwise the file is started
    afresh. Trial ``i`` must depend on ``i`` and the key alone (each trial seeds its own episode),
    so that a resumed evaluation equals an uninterrupted one. ``path=None`` keeps nothing.
    """

    def __init__(self, path: Path | None, key: dict):
        self.path = None if path is None else Path(path)
        self.key = json.dumps(key, sort_keys=True, default=json_default)
        self.records: dict[int, Any] = {}
        if self.path is not None and self.path.exists():
            try:
                blob = torch.load(self.path, map_location="cpu", weights_only=False)
            except Exception as e:  # noqa: BLE001 - a torn or foreign file: start afresh, say why
                log(f"trial cache {self.path}: unreadable ({type(e).__name__}: {e}); recomputing every trial")
                blob = {}
            if blob.get("key") == self.key:
                self.records = dict(blob.get("records", {}))
                log(f"trial cache {self.path}: reusing {len(self.records)} trial(s) (delete the file to recompute)")
            elif blob:
                log(f"trial cache {self.path}: written for other settings, runs or code; recomputing every trial")

    def __contains__(self, i: int) -> bool:
        return i in self.records

    def __getitem__(self, i: int) -> Any:
        return self.records[i]

    def put(self, i: int, record: Any) -> None:
        """Keep trial ``i``'s record and rewrite the file (atomically: a stop never tears it)."""
        self.records[i] = record
        if self.path is None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".tmp")
        torch.save({"key": self.key, "records": self.records}, tmp)
        os.replace(tmp, self.path)


def trial_cache(exp: DictConfig, results: list["RunResult"], part: str, settings: dict) -> TrialCache:
    """The :class:`TrialCache` of one part (e.g. a family) of experiment ``exp``, in
    ``<run_dir>/experiments/<experiment>-<scale>/trials-<part>.pt``, keyed on ``settings``, the runs
    and the code; ``experiment.reuse_trials=false`` recomputes (and rewrites) every trial."""
    cfg = results[0].cfg
    path = Path(cfg.run_dir) / "experiments" / f"{exp.name}-{cfg.scale.name}" / f"trials-{part}.pt"
    runs = [{"env": r.env, "model": r.model, "seed": r.seed, "folder": str(r.folder),
             "run_id": r.metrics.get("run_id"), "global_step": r.metrics.get("global_step")} for r in results]
    key = {"experiment": exp.name, "part": part, "settings": settings, "runs": runs, "code": _code_hash()}
    cache = TrialCache(path, key)
    if not bool(exp.get("reuse_trials", True)) and cache.records:
        log(f"experiment.reuse_trials=false: recomputing the {len(cache.records)} cached trial(s) of {path}")
        cache.records = {}
    return cache


def _compose_run(env: str, model: str, seed: int, overrides: list[str]) -> DictConfig:
    from densephys.compose import compose

    return compose("config", [*overrides, f"env={env}", f"model={model}", f"train.seed={seed}"])


def _finished(folder: Path, cfg: DictConfig) -> dict | None:
    """The metrics of a finished run of exactly this config (up to non-semantic keys), else None.

    A run is finished when its ``metrics.json`` and checkpoint exist, it has the requested
    epochs and a probe, and its stored config (``metrics.json``'s, or the checkpoint's for
    runs written before metrics kept it) agrees with ``cfg`` on every key that changes what it
    computes (:func:`densephys.training.folders.config_differences`). A run that differs only in
    ``probe.*`` is not finished: training it again re-runs the probe alone. One that differs in
    anything else raises :class:`ExperimentError` naming the keys (train would refuse to resume it).
    """
    from densephys.training.folders import config_differences, format_differences, load_checkpoint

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
            log(f"{folder}: probe config changed ({format_differences(probe)}): the probe runs again")
            return None
    if int(m.get("epochs", -1)) != int(cfg.train.epochs) or not m.get("probe"):
        return None
    return m


def record_path(records: Path, cfg: DictConfig) -> Path:
    """Where the run record of the run ``cfg`` describes lies: ``<records>/<run_name>.json``."""
    return Path(records) / f"{cfg.run_name}.json"


def write_record(records: Path, r: RunResult) -> Path:
    """Keep ``r``'s metrics (config, validation, probe) as its run record (atomically). The
    products other experiments kept in the record before (same config) stay in it."""
    path = record_path(records, r.cfg)
    path.parent.mkdir(parents=True, exist_ok=True)
    metrics = dict(r.metrics)
    kept = _record_products(records, r.cfg)
    if kept:
        metrics["products"] = {**kept, **(r.metrics.get("products") or {})}
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"folder": str(r.folder), "metrics": metrics}, indent=1, default=json_default))
    os.replace(tmp, path)
    return path


def product_key(exp: DictConfig) -> dict | None:
    """``{"experiment": name, "settings": {key: value}}`` for the experiment config's
    ``record_products`` keys, or None when the experiment keeps no products in the run records."""
    names = exp.get("record_products")
    if names is None:
        return None
    names = list(names)
    unknown = [k for k in names if k not in exp]
    if unknown:
        raise ExperimentError(f"experiment.record_products names {unknown}, which experiment {exp.name} does not "
                              f"have (its keys: {sorted(exp)})")
    return json.loads(json.dumps({"experiment": str(exp.name), "settings": {
        k: OmegaConf.to_container(exp[k], resolve=True) if OmegaConf.is_config(exp[k]) else exp[k] for k in names}}))


def run_product(exp: DictConfig, r: RunResult) -> Any | None:
    """The numbers the experiment kept for run ``r`` (in its metrics, so in its run record) for
    today's ``record_products`` settings, or None."""
    key = product_key(exp)
    got = (r.metrics.get("products") or {}).get(str(exp.name))
    return got["value"] if key is not None and got is not None and got.get("key") == key else None


def keep_product(exp: DictConfig, r: RunResult, value: Any) -> Any:
    """Keep ``value`` as the experiment's product of run ``r`` (written into its run record by the
    runner after the analysis); returns ``value`` as stored (JSON round trip)."""
    key = product_key(exp)
    if key is None:
        raise ExperimentError(f"experiment {exp.name} has no record_products: it keeps no products in run records")
    value = json.loads(json.dumps(value, default=json_default))
    r.metrics.setdefault("products", {})[str(exp.name)] = {"key": key, "value": value}
    return value


def _record_products(records: Path, cfg: DictConfig) -> dict:
    """The products kept in the run record of ``cfg`` if it is of exactly this config, else ``{}``."""
    from densephys.training.folders import config_differences

    try:
        m = json.loads(record_path(records, cfg).read_text())["metrics"]
    except (OSError, ValueError, KeyError):
        return {}
    if m.get("config") is None or config_differences(m["config"], OmegaConf.to_container(cfg, resolve=True)):
        return {}
    return dict(m.get("products") or {})


def read_record(records: Path, cfg: DictConfig, product: dict | None = None) -> dict | None:
    """The metrics of the run record for ``cfg``, if there is one of exactly this config (every
    semantic key, ``train.epochs`` and ``probe.*`` included) with a probe, and (where ``product``,
    a :func:`product_key`, is given) with that experiment's product for those settings; else None
    (logged)."""
    from densephys.training.folders import config_differences, format_differences

    path = record_path(records, cfg)
    if not path.exists():
        return None
    try:
        m = json.loads(path.read_text())["metrics"]
    except (OSError, ValueError, KeyError) as e:
        log(f"run record {path} unreadable ({e}): not used")
        return None
    stored = m.get("config")
    if stored is None or not m.get("probe"):
        log(f"run record {path} has no config or no probe: not used")
        return None
    diffs = config_differences(stored, OmegaConf.to_container(cfg, resolve=True))
    if diffs:
        log(f"run record {path} is of another config ({format_differences(diffs)}): not used")
        return None
    if product is not None:
        got = (m.get("products") or {}).get(product["experiment"])
        if got is None or got.get("key") != product:
            log(f"run record {path} has no {product['experiment']} numbers for the settings "
                f"{product['settings']}" + (f" (it has them for {got.get('key', {}).get('settings')})" if got else "")
                + ": not used")
            return None
    return m


def _train_or_reuse(env: str, model: str, seed: int, overrides: list[str], train: bool = True,
                    records: Path | None = None, product: dict | None = None) -> RunResult | None:
    """The run's results: reused if finished, else taken from its run record (where ``records``
    is given), else trained (or None when ``train`` is False)."""
    from densephys.training.folders import run_folder
    from densephys.training import run

    cfg = _compose_run(env, model, seed, overrides)
    folder = run_folder(cfg)
    t0 = time.perf_counter()
    metrics = _finished(folder, cfg)
    reused = metrics is not None
    if reused and records is not None:  # the products its record keeps (module docs)
        if kept := _record_products(records, cfg):
            metrics["products"] = kept
    if metrics is None and records is not None and (metrics := read_record(records, cfg, product)) is not None:
        return RunResult(env, model, seed, folder, metrics, cfg, time.perf_counter() - t0, True,
                         record=record_path(records, cfg))
    if metrics is None:
        if not train:
            return None
        metrics = run(cfg)
    return RunResult(env, model, seed, folder, metrics, cfg, time.perf_counter() - t0, reused)


def _train_in_parallel(plan: list[tuple[str, str, int]], overrides: list[str], jobs: int,
                       records: Path | None = None, product: dict | None = None) -> dict:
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
    from densephys.training.folders import run_folder

    todo, collected = [], set()
    for env, model, seed in plan:
        cfg = _compose_run(env, model, seed, overrides)
        if _finished(run_folder(cfg), cfg) is not None or (records is not None and read_record(records, cfg, product)):
            continue
        key = str(dataset_path(cfg, "train"))
        if key not in collected:
            log(f"collecting the datasets of env {env} (if missing) before the parallel runs")
            collect_splits(cfg, progress=bool(cfg.train.progress))
            collected.add(key)
        todo.append((env, model, seed, run_folder(cfg)))
    if not todo:
        return {}, set()
    extra = [] if any(_key_of(o) == "train.num_threads" for o in overrides) else \
        [f"train.num_threads={max(1, (os.cpu_count() or 1) // jobs)}"]
    log(f"training {len(todo)} run(s), {jobs} at a time ({extra or 'threads as given'})")

    def one(item):
        env, model, seed, folder = item
        folder.mkdir(parents=True, exist_ok=True)
        log_path = folder / "train.log"
        cmd = [sys.executable, "-m", "densephys.train", *overrides, *extra, f"env={env}", f"model={model}",
               f"train.seed={seed}"]
        t0 = time.perf_counter()
        log(f"start {env}/{model}/seed {seed}: {log_path}")
        with open(log_path, "a") as f:
            rc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=dict(os.environ, HYDRA_FULL_ERROR="1")).returncode
        log(f"end {env}/{model}/seed {seed}: exit {rc} ({time.perf_counter() - t0:.0f} s)")
        return (env, model, seed), rc, log_path

    with ThreadPoolExecutor(max_workers=jobs) as pool:
        done = list(pool.map(one, todo))
    return {k: log for k, rc, log in done if rc != 0}, {k for k, rc, _ in done if rc == 0}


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


ORACLE_PRODUCT = {"experiment": "motion_oracle", "settings": {"version": 1}}  # bump when the oracle changes


def motion_oracle(res: RunResult) -> dict[str, float]:
    """D_err of the run's own probe (30-way linear, same train sequences, same C) on the *exact*
    centroid motions of its datasets (:mod:`densephys.oracle`): what a linear read-out of the
    motions gets from this data, a reference for the learned representations.

    It depends on the run's config alone (its datasets and probe settings), so it is kept in the
    run's metrics, hence in its run record (product ``motion_oracle``): a run taken from its record
    needs no datasets for it."""
    from densephys.data import load_dataset
    from densephys.data.splits import collect_splits, dataset_path
    from densephys.analysis.motion import oracle_probe

    got = (res.metrics.get("products") or {}).get(ORACLE_PRODUCT["experiment"])
    if got is not None and got.get("key") == ORACLE_PRODUCT:
        return dict(got["value"])
    t0 = time.perf_counter()
    if not (dataset_path(res.cfg, "train").exists() and dataset_path(res.cfg, "test").exists()):
        log(f"exact-motion oracle {res.env}: collecting its datasets first (the run came from its record)")
        collect_splits(res.cfg, progress=bool(res.cfg.train.progress))
    n = res.cfg.probe.train_sequences
    out = oracle_probe(load_dataset(dataset_path(res.cfg, "train")), load_dataset(dataset_path(res.cfg, "test")),
                       num_train=None if n is None else int(n), C=float(res.cfg.probe.C))
    d = {p: float(out[p]["linear_d_err"]) for p in PROPS}
    log(f"exact-motion oracle {res.env}: friction {d['friction']:.2f}, mass {d['mass']:.2f} "
         f"({time.perf_counter() - t0:.0f} s)")
    res.metrics.setdefault("products", {})[ORACLE_PRODUCT["experiment"]] = {"key": ORACLE_PRODUCT, "value": d}
    return d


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
    """``[N, H, W]`` bool object masks of ``[N, 1, H, W]`` depth images (OpenCV, :mod:`densephys.analysis.silhouettes`)."""
    from densephys.analysis.silhouettes import silhouette_mask

    return torch.from_numpy(np.stack([silhouette_mask(d) for d in depth.numpy()]))


def run_experiment(overrides: list[str]) -> dict:
    """Run the experiment the overrides name (see the module docs); returns its results."""
    from densephys.compose import compose

    exp_over, run_over = split_overrides(list(overrides))
    exp = compose("evaluate", exp_over).experiment
    analyse = get_experiment(str(exp.name))
    scale = _scale_of(run_over)
    per_run = _run_overrides(exp, scale, run_over)
    seeds = [int(s) for s in exp.seeds]
    if not seeds:
        raise ExperimentError("experiment.seeds is empty; give at least one seed, e.g. experiment.seeds=[0]")
    log(f"experiment {exp.name} at scale {scale}: {len(exp.runs)} runs x {len(seeds)} seeds; "
        f"run overrides {per_run}")
    t_start = time.perf_counter()
    results, missing = _gather_runs(exp, seeds, per_run, scale)
    out_dir = Path(exp.results_dir) / scale
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    from densephys.training import thread_limits

    with thread_limits(results[0].cfg.train.num_threads):  # the runs' thread count (train.num_threads=1 beside others)
        analysis = analyse(exp, results, out_dir, seeds)
    for r in results:  # again, with the products the analysis kept (record_products, the motion oracle)
        if r.metrics.get("products"):
            write_record(records_dir(exp, scale), r)
    analysis_s = time.perf_counter() - t0
    wall = time.perf_counter() - t_start
    runs_info = [_run_info(r) for r in results]
    when = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    command = ("python -m densephys.evaluate " + " ".join(overrides)).strip()
    md = _markdown(exp, analysis, scale, seeds, per_run, missing, runs_info, when, command, wall, analysis_s)
    (out_dir / f"{exp.name}.md").write_text("\n".join(md) + "\n")
    result = {"experiment": exp.name, "scale": scale, "seeds": seeds, "run_overrides": per_run, "date": when,
              "command": command, "missing": missing, "tables": analysis.tables, "targets": analysis.targets,
              "runs": runs_info, "wall_seconds": wall, "figures": {k: str(v) for k, v in analysis.figures.items()}}
    (out_dir / f"{exp.name}.json").write_text(json.dumps(result, indent=2, default=json_default))
    cfg0 = results[0].cfg
    _log_wandb(cfg0.logger, Path(cfg0.run_dir), exp, scale, result, analysis.lines, analysis.figures)
    log(f"wrote {out_dir / (exp.name + '.md')} ({wall:.0f} s)")
    print("\n".join(analysis.lines), flush=True)
    for t in analysis.targets:
        print(t, flush=True)
    return result


def _run_overrides(exp: DictConfig, scale: str, run_over: list[str]) -> list[str]:
    """The experiment's ``run_overrides`` for this scale, then the command line's."""
    by_scale = exp.get("run_overrides") or {}
    if by_scale and scale not in by_scale:
        log(f"experiment.run_overrides has no entry for scale {scale!r} (only {sorted(by_scale)}): its runs "
            f"use the scale's own sizes; add experiment.run_overrides.{scale}=[...] to change them")
    return [*list(by_scale.get(scale) or []), *run_over]


def records_dir(exp: DictConfig, scale: str) -> Path:
    """``<results_dir>/<scale>/runs``: the run records (module docs)."""
    return Path(exp.results_dir) / scale / "runs"


def _gather_runs(exp: DictConfig, seeds: list[int], per_run: list[str], scale: str) -> tuple[list[RunResult], list[dict]]:
    """Every (run, seed) of the experiment, reused, taken from its run record (``use_records``)
    or trained (``experiment.train_missing``, ``experiment.jobs``); returns the finished ones and
    those left out."""
    plan = [(r.env, r.model, s) for s in seeds for r in exp.runs]
    train_missing = bool(exp.get("train_missing", True))
    use_records = exp.get("use_records", False)
    if not isinstance(use_records, bool):
        raise ExperimentError(f"experiment.use_records={use_records!r}: expected true or false")
    records = records_dir(exp, scale) if use_records else None
    product = product_key(exp)
    jobs = exp.get("jobs", 1)
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ExperimentError(f"experiment.jobs={jobs!r}: expected a positive integer (training processes at once)")
    failed, trained = (_train_in_parallel(plan, per_run, jobs, records, product) if (train_missing and jobs > 1)
                       else ({}, set()))
    results, missing = [], []
    for i, (env, model, seed) in enumerate(plan):
        tag = f"run {i + 1}/{len(plan)}"
        log(f"{tag}: env={env} model={model} seed={seed}")
        if (env, model, seed) in failed:
            log(f"{tag} failed in its own process (log: {failed[env, model, seed]}): left out")
            missing.append({"env": env, "model": model, "seed": seed, "failed": str(failed[env, model, seed])})
            continue
        r = _train_or_reuse(env, model, seed, per_run, train=train_missing, records=records, product=product)
        if r is None:
            log(f"{tag} not finished and experiment.train_missing=false: left out")
            missing.append({"env": env, "model": model, "seed": seed})
            continue
        if (env, model, seed) in trained:
            r.reused = False
        log(f"{tag} {'from its run record' if r.record else 'reused' if r.reused else 'trained'}: "
            f"{r.record or r.folder} ({r.seconds:.0f} s)")
        if r.record is None:  # at once, so that a stop before the analysis keeps the finished runs
            write_record(records_dir(exp, scale), r)
        results.append(r)
    if not results:
        raise ExperimentError(f"no finished runs for experiment {exp.name} at scale {scale} "
                              "(experiment.train_missing=false trains none)")
    return results, missing


def _run_info(r: RunResult) -> dict:
    m = r.metrics
    return {"env": r.env, "model": r.model, "seed": r.seed, "folder": str(r.folder),
            "reused": "record" if r.record else r.reused, "record": None if r.record is None else str(r.record),
            "epochs": m.get("epochs"), "train_sequences": m.get("train_sequences"),
            "test_sequences": m.get("test_sequences"), "train_seconds": m.get("train_seconds_all_invocations"),
            "total_seconds_last_invocation": (m.get("timings_s") or {}).get("total_this_invocation"),
            "val": m.get("val")}


def _markdown(exp, analysis, scale, seeds, per_run, missing, runs_info, when, command, wall, analysis_s) -> list[str]:
    md = [f"# {exp.title}", "",
          f"`{command}` — {when}; scale `{scale}`, seeds {seeds}, run overrides `{per_run}`.",
          f"Mean ± standard deviation over {len(seeds)} training seed(s) (datasets shared); paper: simulation numbers.",
          "", *analysis.lines, "", *analysis.notes]
    if analysis.figures:
        md += [f"![{k}]({v.name})" for k, v in analysis.figures.items()] + [""]
    if missing:
        md += ["Runs not finished yet, left out of the tables (`experiment.train_missing=false`, or failed): "
               + ", ".join(f"{m['env']}/{m['model']}/seed {m['seed']}"
                           + (f" (failed, log `{m['failed']}`)" if m.get("failed") else "") for m in missing) + ".", ""]
    md += ["## Targets", "", *analysis.targets, "", "## Runs", "",
           "| env | model | seed | epochs | train seq. | train s | reused | run folder (or record) |", "|---|---|---|---|---|---|---|---|"]
    for ri in runs_info:
        md.append(f"| {ri['env']} | {ri['model']} | {ri['seed']} | {ri['epochs']} | {ri['train_sequences']} | "
                  f"{(ri['train_seconds'] or 0):.0f} | {ri['reused']} | `{ri.get('record') or ri['folder']}` |")
    train_s = sum(float(ri["train_seconds"] or 0) for ri in runs_info)
    md += ["", f"Wall time of this command: {wall:.0f} s (analysis {analysis_s:.0f} s); training time of the runs "
           f"(all their invocations): {train_s:.0f} s."]
    return md


def json_default(o: Any) -> Any:
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, (np.ndarray, torch.Tensor)):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _log_wandb(logger_cfg, run_dir: Path, exp, scale: str, result: dict, lines: list[str], figures: dict) -> None:
    from densephys.training.logger import make_logger, new_run_id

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
