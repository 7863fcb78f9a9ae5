"""Run records and trial caches: what an experiment keeps between invocations and machines.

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

Trial caches (:class:`TrialCache`, :func:`trial_cache`): the per-trial records of a long evaluation
(planning, the novel task), so that a stopped evaluation resumes at its first missing trial.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from densephys.experiments import ExperimentError, RunResult, log
from densephys.io import atomic_write, json_default, write_json

__all__ = ["TrialCache", "trial_cache", "read_record", "write_record", "record_path", "records_dir", "product_key",
           "run_product", "keep_product"]


# What a cached trial's result cannot depend on: training, collection, benchmarks, the apps and the
# diagnostics of a trained memory (read by the diagnose app alone). A trial
# evaluates a trained run (its folder, id and step are in the key) through the envs, policies, models,
# probes and experiments, so a change to these leaves its cache valid.
_TRIAL_CODE_EXCLUDED = ("training/", "benchmarks/", "train.py", "collect.py", "bench.py", "diagnose.py",
                        "oracle.py", "sim2real.py", "evaluate.py", "data/collect.py", "data/export.py",
                        "data/importer.py", "data/integrity.py", "analysis/diagnostics.py", "analysis/accumulation.py")


def _semantic_source(src: bytes) -> str:
    """The code of a module without its comments, docstrings and layout (``ast.dump`` of it with
    every docstring removed), so that editing documentation does not change the code hash."""
    import ast

    tree = ast.parse(src)
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(body, list) and body and isinstance(body[0], ast.Expr)
                and isinstance(body[0].value, ast.Constant) and isinstance(body[0].value.value, str)):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree, include_attributes=False)


def _code_hash(roots: dict[str, Path] | None = None) -> str:
    """SHA-1 of the code a cached trial runs: the package's Python sources but those of
    ``_TRIAL_CODE_EXCLUDED``, each without comments and docstrings (:func:`_semantic_source`).
    A cached trial is reused only by the same code. ``roots``: ``{package: folder}``, the installed
    ``densephys``, ``densephys.envs`` and ``densephys.policies`` when ``None``."""
    import importlib

    if roots is None:  # three folders in an editable install
        roots = {pkg: Path(importlib.import_module(pkg).__file__).resolve().parent
                 for pkg in ("densephys", "densephys.envs", "densephys.policies")}
    files = set()
    for pkg, root in roots.items():
        files |= {(pkg, f.relative_to(root).as_posix(), f) for f in Path(root).rglob("*.py")}
    h = hashlib.sha1()
    for pkg, rel, f in sorted(files):
        if pkg == "densephys" and rel.startswith(_TRIAL_CODE_EXCLUDED):
            continue
        h.update(f"{pkg}:{rel}".encode())
        h.update(_semantic_source(f.read_bytes()).encode())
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
        blob = {"key": self.key, "records": self.records}
        atomic_write(self.path, lambda tmp: torch.save(blob, tmp))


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
    if not exp.reuse_trials and cache.records:
        log(f"experiment.reuse_trials=false: recomputing the {len(cache.records)} cached trial(s) of {path}")
        cache.records = {}
    return cache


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
    write_json(path, {"folder": str(r.folder), "metrics": metrics}, indent=1)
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


def records_dir(exp: DictConfig, scale: str) -> Path:
    """``<results_dir>/<scale>/runs``: the run records (module docs)."""
    return Path(exp.results_dir) / scale / "runs"
