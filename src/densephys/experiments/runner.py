"""The experiment runner: plans the (run, seed) pairs of an experiment, trains or reuses them,
hands them to the experiment's module for its tables, and writes the results.

The paper's evaluation suite: ``python -m densephys.evaluate experiment=<name> [overrides]``.

One command runs a whole experiment: every ``(run, seed)`` of the experiment is a run of the
main job (``densephys.training.run``) in its own run folder (the default ``run_name``:
``<env>-<scale>/<model>-e<epochs>-s<seed>``), so finished runs are reused (also those of the
main job and of other experiments: the decoding and ablation experiments share their
slide + collide DensePhysNet runs), interrupted ones resume from their checkpoints, and the
datasets of an env are collected once. Rerunning a finished experiment only redoes the tables.

Overrides: those whose key starts with ``experiment`` configure the experiment (its keys, their
defaults and meanings: :class:`densephys.config.ExperimentConfig`; ``experiment.seeds=[0]``,
``experiment.results_dir=out``, ``experiment.train_missing=false``: tabulate the finished runs only, training nothing; ``experiment.jobs=2``: train the missing runs two at a
time, each in its own process with half the cores, logging to ``<run folder>/train.log``); every other one (``scale=paper``,
``train.epochs=5``, ``workers=1``, ``logger.mode=disabled``, ``data_dir=...``, ``run_dir=...``) is
passed to every run, after the experiment's own ``run_overrides`` for that scale. ``env=``,
``model=`` and ``train.seed=`` are set by the experiment.

Outputs in ``<results_dir>/<scale>/``: ``<experiment>.md`` (tables in the paper's layout, our
mean +- standard deviation over seeds beside the paper's numbers, and a check of the issue's
targets), ``<experiment>.json`` (every per-seed number), PNG figures; the same tables and
figures in an offline wandb run in ``<run_dir>/experiments/<experiment>-<scale>/``.

Run records and trial caches: :mod:`densephys.experiments.records`; the tables' numbers and
formats: :mod:`densephys.experiments.tables`.
"""

from __future__ import annotations

import json
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from densephys.config import experiment_config_from
from densephys.experiments import ExperimentError, RunResult, get_experiment, log
from densephys.experiments.records import (_record_products, product_key, read_record, record_path, records_dir,
                                           write_record)
from densephys.io import write_json

__all__ = ["split_overrides", "run_experiment"]

_RESERVED = ("env", "model", "train.seed", "run_name")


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


def _train_or_reuse(env: str, model: str, seed: int, overrides: list[str], train: bool = True,
                    records: Path | None = None, product: dict | None = None) -> RunResult | None:
    """The run's results: reused if finished, else taken from its run record (where ``records``
    is given), else trained (or None when ``train`` is False)."""
    from densephys.training import run
    from densephys.training.folders import run_folder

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


def run_experiment(overrides: list[str]) -> dict:
    """Run the experiment the overrides name (see the module docs); returns its results."""
    from densephys.compose import compose

    exp_over, run_over = split_overrides(list(overrides))
    exp = compose("evaluate", exp_over).experiment
    experiment_config_from(exp)  # every value checked (densephys.config.ExperimentConfig), naming experiment.<field>
    analyse = get_experiment(str(exp.name))
    scale = _scale_of(run_over)
    per_run = _run_overrides(exp, scale, run_over)
    seeds = [int(s) for s in exp.seeds]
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
    write_json(out_dir / f"{exp.name}.json", result)
    cfg0 = results[0].cfg
    _log_wandb(cfg0.logger, Path(cfg0.run_dir), exp, scale, result, analysis.lines, analysis.figures)
    log(f"wrote {out_dir / (exp.name + '.md')} ({wall:.0f} s)")
    print("\n".join(analysis.lines), flush=True)
    for t in analysis.targets:
        print(t, flush=True)
    return result


def _run_overrides(exp: DictConfig, scale: str, run_over: list[str]) -> list[str]:
    """The experiment's ``run_overrides`` for this scale, then the command line's."""
    by_scale = exp.run_overrides
    if by_scale and scale not in by_scale:
        log(f"experiment.run_overrides has no entry for scale {scale!r} (only {sorted(by_scale)}): its runs "
            f"use the scale's own sizes; add experiment.run_overrides.{scale}=[...] to change them")
    return [*list(by_scale.get(scale) or []), *run_over]


def _gather_runs(exp: DictConfig, seeds: list[int], per_run: list[str], scale: str) -> tuple[list[RunResult], list[dict]]:
    """Every (run, seed) of the experiment, reused, taken from its run record (``use_records``)
    or trained (``experiment.train_missing``, ``experiment.jobs``); returns the finished ones and
    those left out."""
    plan = [(r.env, r.model, s) for s in seeds for r in exp.runs]
    train_missing = bool(exp.train_missing)
    records = records_dir(exp, scale) if exp.use_records else None
    product = product_key(exp)
    jobs = int(exp.jobs)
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


def first_table(lines: list[str]) -> tuple[list[str], list[list[str]]]:
    """The header and rows of the first markdown table of ``lines`` (an analysis' table lines, which
    may hold more tables after a blank line: the exploration's downstream one)."""
    cells = []
    for ln in lines:
        if not ln.lstrip().startswith("|"):
            if cells:
                break
            continue
        cells.append([c.strip() for c in ln.strip().strip("|").split("|")])
    if len(cells) < 2:
        raise ValueError(f"no markdown table (a header and a separator line) in the {len(lines)} lines given")
    return cells[0], cells[2:]


def _log_wandb(logger_cfg, run_dir: Path, exp, scale: str, result: dict, lines: list[str], figures: dict) -> None:
    from densephys.training.logger import make_logger, new_run_id

    folder = run_dir / "experiments" / f"{exp.name}-{scale}"
    logger = make_logger(logger_cfg, folder, new_run_id(), {"experiment": OmegaConf.to_container(exp, resolve=True),
                                                             "scale": scale, "runs": result["runs"]},
                         name=f"{exp.name}-{scale}")
    try:
        header, rows = first_table(lines)
        logger.log_table(f"{exp.name}/table", header, rows, step=0)
        if figures:
            logger.log_images({f"{exp.name}/{k}": v for k, v in figures.items()}, step=0)
        logger.summary({"targets": "\n".join(result["targets"])})
    finally:
        logger.finish()
