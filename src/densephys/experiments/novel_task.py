"""The novel collision task (paper 4.4): decoded properties drive a physics engine.

Per trial, on a novel shape with grid properties: the robot interacts ``interactions`` times with
one object at the workspace centre (balanced-random slides and collisions; slides only for the
slide-only model), with no fine-tuning; each trained model's representation at that step is
decoded by the decoding experiment's decoders (30-way linear, fit on the run's train split at the
same step) into friction and mass: the expected value under the decoder's probabilities (rows
without a suffix) and the most probable bin (``argmax``). Then an auxiliary cube is launched at
the object (:class:`densephys.envs.novel_task.CubeHitTask`, a second SAPIEN scene into which the
object is copied): the (cube mass, speed) of the 11 x 11 grid whose hit, simulated with the
*decoded* properties, ends the object nearest a target north of it is executed with the *true*
properties, and the distance to the target is scored. References: the same search with the true
properties (the best the grid allows) and with the prior mean.

Targets: uniform in ``target_range`` metres north of the object; by default the range of ends
that the grid reaches for the prior-mean object (measured; the paper's 0.1-0.3 m is beyond what
our cube reaches, see :mod:`densephys.envs.novel_task`).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from omegaconf import DictConfig, OmegaConf

from densephys.experiments import Analysis, ExperimentError, RunResult, log, register_experiment
from densephys.experiments.records import keep_product, run_product, trial_cache
from densephys.experiments.tables import fmt, mean_std, separation

LABELS = {"densephysnet": "DensePhysNet, slide + collide (expected value)",
          "densephysnet_argmax": "DensePhysNet, slide + collide (argmax)",
          "densephysnet_slide": "DensePhysNet, slide only (expected value)",
          "inverse": "inverse model (expected value)", "pushnet": "Push-Net-style LSTM (expected value)",
          "true_properties": "true properties (reference)", "prior": "prior mean (reference)"}
REFERENCES = ("true_properties", "prior")


def _params(exp: DictConfig, scale: str) -> dict:
    p = {k: OmegaConf.to_container(v, resolve=True) if OmegaConf.is_config(v) else v
         for k, v in exp.items() if k in ("trials", "interactions", "target_range", "seed")}
    p.update(OmegaConf.to_container(exp.by_scale, resolve=True).get(scale) or {})
    if not isinstance(p["trials"], int) or p["trials"] < 1:
        raise ExperimentError(f"experiment.trials={p['trials']!r}: expected a positive integer")
    if not isinstance(p["interactions"], int) or p["interactions"] < 1:
        raise ExperimentError(f"experiment.interactions={p['interactions']!r}: expected a positive integer")
    tr = p["target_range"]
    if tr is not None and not (isinstance(tr, list) and len(tr) == 2 and 0 <= tr[0] < tr[1]):
        raise ExperimentError(f"experiment.target_range={tr!r}: expected null (measured) or [near, far] metres")
    return p


def _task_config(run: RunResult):
    from densephys.envs import TaskConfig

    task = OmegaConf.to_container(run.cfg.env.task, resolve=True)
    task.update(shape_split="test", start_half=0.001)  # the object starts at the workspace centre
    return TaskConfig.from_dict(task)


def fit_decoders(run: RunResult, step: int) -> dict:
    """The run's 30-way friction and mass decoders on its R_p features at ``step`` (train split,
    the probe's number of sequences and C), as in the decoding experiment."""
    from densephys.data.sequences import load_sequences
    from densephys.data.splits import dataset_path
    from densephys.training.validation import extract_representations
    import torch

    from densephys.analysis.probes import fit_property_decoders
    from densephys.training.folders import load_trained_model

    model = load_trained_model(run.folder)
    n = run.cfg.probe.train_sequences
    data = load_sequences(dataset_path(run.cfg, "train"), max_sequences=None if n is None else int(n))
    if step >= data.steps:
        raise ExperimentError(f"experiment.interactions={step}: the run's sequences have only {data.steps} steps")
    reps = extract_representations(model, data, pool=int(run.cfg.probe.pool))
    x = reps["R_p"][:, step]
    dec = fit_property_decoders(x, {prop: reps[f"{prop}_bin"] for prop in ("friction", "mass")},
                                C=float(run.cfg.probe.C), workers=torch.get_num_threads())
    return {"model": model, "decoders": dec, "pool": int(run.cfg.probe.pool)}


def decode(fitted: dict, rollout, step: int) -> dict:
    """Expected and argmax friction / mass of one explored sequence (``[T]`` rollout)."""
    from densephys.data.sequences import Sequences
    from densephys.envs.properties import FRICTION_GRID, MASS_GRID
    from densephys.training.validation import extract_representations

    seq = Sequences.from_tensordict(rollout[None])
    x = extract_representations(fitted["model"], seq, pool=fitted["pool"])["R_p"][:, step]
    out = {}
    for prop, grid in (("friction", FRICTION_GRID), ("mass", MASS_GRID)):
        p = fitted["decoders"][prop].predict_proba(x)[0]
        out[prop] = {"expected": float(p @ grid), "argmax": float(grid[int(np.argmax(p))])}
    return out


def _explore(env, policy, steps: int, seed: int):
    env.set_seed(seed)
    policy.set_seed(seed)
    return env.rollout(steps, policy, auto_reset=True, break_when_any_done=False)


def measure_target_range(hit_task, shape_id: int) -> list[float]:
    """The nearest and farthest end (m north of the start) of the grid's hits on a prior-mean object."""
    from densephys.envs.novel_task import search_hit
    from densephys.policies.planners import prior_properties

    pr = prior_properties()
    hit_task.place(shape_id, [0, 0, 0, 1, 0, 0, 0], pr["mass"], pr["friction"])
    ends = search_hit(hit_task, [0.0, 0.0])["ends"][..., 1]
    return [float(ends.min()), float(ends.max())]


def _row_name(r: RunResult) -> str:
    """The table row of run ``r``; the slide-only DensePhysNet run is ``densephysnet_slide``."""
    return "densephysnet_slide" if (r.env == "slide" and r.model == "densephysnet") else r.model


def _row_names(r: RunResult) -> list[str]:
    """Every row run ``r`` gives (DensePhysNet slide + collide also gives its argmax row)."""
    name = _row_name(r)
    return [name, "densephysnet_argmax"] if name == "densephysnet" else [name]


def _fit_all(results: list[RunResult], step: int) -> dict[tuple[str, int], dict]:
    """Every run's model and decoders, by (row name, seed)."""
    fitted = {}
    for r in results:
        name = _row_name(r)
        t0 = time.perf_counter()
        fitted[(name, r.seed)] = f = fit_decoders(r, step)
        f["env"] = r.env
        log(f"novel task: decoders of {r.env}/{r.model}/seed {r.seed} at step {step} ({time.perf_counter() - t0:.0f} s)")
    return fitted


class _Trial:
    """One trial's scene in the cube task and its target; scores a property estimate by the
    distance that its chosen hit, executed with the true properties, leaves (cached per estimate)."""

    def __init__(self, hit_task, target):
        self.hit_task, self.target, self.cache, self.search_s = hit_task, target, {}, []

    def error(self, mass: float | None, friction: float | None) -> float:
        from densephys.envs.novel_task import search_hit

        key = (None if mass is None else round(mass, 6), None if friction is None else round(friction, 6))
        if key not in self.cache:
            t0 = time.perf_counter()
            best = search_hit(self.hit_task, self.target, mass=mass, friction=friction)
            self.search_s.append(time.perf_counter() - t0)
            end = self.hit_task.what_if_hit(0, best["cube_mass"], best["cube_speed"])[0, :2]  # the true properties
            self.cache[key] = float(np.linalg.norm(end - self.target))
        return self.cache[key]


def run_trials(fitted: dict, envs: dict, hit_task, trials: int, step: int, seed0: int, trange, cache=None) -> dict:
    """Explore, decode, search and score every trial; ``{"errors": {name: {seed: [m]}}, "decoded":
    [...], "search_s": [...]}``. ``cache`` (a :class:`~densephys.experiments.records.TrialCache`)
    keeps each trial's record as it finishes and supplies those already kept."""
    from densephys.policies.exploration import BalancedRandomPolicy

    policies = {name: BalancedRandomPolicy(env.config) for name, env in envs.items()}
    errors: dict[str, dict[int, list[float]]] = {}
    decoded, search_s = [], []
    t_start = time.perf_counter()
    for i in range(trials):
        if cache is not None and i in cache and all(key in cache[i]["errors"] for key in fitted):
            rec = cache[i]  # (a kept trial is recomputed when it lacks a run decoded here)
        else:
            rec = _trial(fitted, envs, policies, hit_task, step, seed0 + i, trange)
            if cache is not None:
                cache.put(i, rec)
        for (name, seed), value in rec["errors"].items():
            errors.setdefault(name, {}).setdefault(seed, []).append(value)
        decoded += [{"trial": i, **d} for d in rec["decoded"]]
        search_s += rec["search_s"]
        if i == 0 or (i + 1) % 20 == 0:
            log(f"novel task: trial {i + 1}/{trials} ({time.perf_counter() - t_start:.0f} s)")
    return {"errors": errors, "decoded": decoded, "search_s": search_s}


def _trial(fitted: dict, envs: dict, policies: dict, hit_task, step: int, seed: int, trange) -> dict:
    """One trial (episode seed ``seed``): ``{"errors": {(name, seed): m}, "decoded": [...], "search_s": [...]}``."""
    from densephys.policies.planners import prior_properties

    main = "slide_collide" if "slide_collide" in envs else next(iter(envs))
    rolls = {name: _explore(env, policies[name], step + 1, seed) for name, env in envs.items()}
    task = envs[main].task  # the hit happens where the slide + collide exploration left the object
    phys = task.physics()
    truth = {"mass": float(phys["mass"][0]), "friction": float(phys["friction"][0])}
    pose = task.object_poses()[0]
    hit_task.place(int(phys["shape_id"][0]), pose, truth["mass"], truth["friction"])
    trial = _Trial(hit_task, pose[:2].astype(np.float64) + np.array([0.0, np.random.default_rng(seed).uniform(*trange)]))
    prior = prior_properties()
    errors = {("true_properties", -1): trial.error(None, None),
              ("prior", -1): trial.error(prior["mass"], prior["friction"])}
    decoded = []
    for (name, s), f in fitted.items():
        d = decode(f, rolls[f["env"]], step)
        decoded.append({"name": name, "seed": s, "decoded": d, "true": truth})
        errors[(name, s)] = trial.error(d["mass"]["expected"], d["friction"]["expected"])
        if name == "densephysnet":
            errors[("densephysnet_argmax", s)] = trial.error(d["mass"]["argmax"], d["friction"]["argmax"])
    return {"errors": errors, "decoded": decoded, "search_s": trial.search_s}


def _tables(res: dict, seeds: list[int]) -> tuple[list[dict], dict]:
    rows = []
    order = ["densephysnet", "densephysnet_argmax", "densephysnet_slide", "inverse", "pushnet", *REFERENCES]
    errors = res["errors"]
    for name in [n for n in order if n in errors] + [n for n in errors if n not in order]:
        per_seed = [float(np.mean(v)) for v in errors[name].values()]
        rows.append({"name": name, "label": LABELS.get(name, name), "error_m": mean_std(per_seed),
                     "trial_std_m": float(np.std([x for v in errors[name].values() for x in v]))})
    dec_err: dict[str, dict[str, list[float]]] = {}
    for rec in res["decoded"]:  # how far the decoded properties the search used were from the truth
        e = dec_err.setdefault(rec["name"], {"friction": [], "mass": []})
        for prop in ("friction", "mass"):
            e[prop].append(abs(rec["decoded"][prop]["expected"] - rec["true"][prop]))
    return rows, {n: {prop: float(np.mean(v)) for prop, v in e.items()} for n, e in dec_err.items()}


def _plot(out_dir: Path, name: str, rows: list[dict], decoded: list[dict]) -> Path:
    """Left: distance to the target per method (mean ± std over seeds; references hatched).
    Right: the decoded (expected) against the true friction and mass of each trial, per method."""
    from densephys.training.pictures import pyplot

    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2), gridspec_kw={"width_ratios": [1.4, 1, 1]})
    ax = axes[0]
    y = np.arange(len(rows))[::-1]
    means = [r["error_m"]["mean"] or 0.0 for r in rows]
    stds = [r["error_m"]["std"] or 0.0 for r in rows]
    bars = ax.barh(y, means, xerr=stds, color=["0.75" if r["name"] in REFERENCES else "C0" for r in rows])
    for b, r in zip(bars, rows):
        if r["name"] in REFERENCES:
            b.set_hatch("//")
    ax.set_yticks(y, [r["label"] for r in rows], fontsize=8)
    ax.set_xlabel("distance of the object from the target (m)")
    ax.set_title("novel task: mean ± std over seeds")
    names = list(dict.fromkeys(d["name"] for d in decoded))
    for ax, prop, unit in ((axes[1], "friction", ""), (axes[2], "mass", " (kg)")):
        for k, n in enumerate(names):
            pts = np.array([(d["true"][prop], d["decoded"][prop]["expected"]) for d in decoded if d["name"] == n])
            ax.scatter(pts[:, 0], pts[:, 1], s=6, alpha=0.5, color=f"C{k}", label=LABELS.get(n, n).split(" (")[0])
        lo, hi = ax.get_xlim()
        ax.plot([lo, hi], [lo, hi], "k--", lw=0.8)
        ax.set_xlabel(f"true {prop}{unit}")
        ax.set_ylabel(f"decoded {prop}{unit} (expected value)")
        ax.set_title(f"decoded {prop}, every trial and seed")
    axes[2].legend(fontsize=7, markerscale=2)
    fig.tight_layout()
    path = out_dir / f"{name}.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def paired_gap(errors: dict, a: str, b: str) -> dict | None:
    """Row ``b``'s distance minus row ``a``'s, paired trial by trial: the trials are the same at
    every seed (seeded per trial), so per trial the gap is averaged over the seeds both rows have
    (a reference, with one value per trial, pairs with every seed of the other row), and its mean
    and standard error are taken over the trials. That judges the gap between these trained
    models more tightly than the seeds' spread does, but says nothing of a new training seed.
    ``errors`` is ``{row: {seed: [m per trial]}}``; ``None`` when the rows share no seed."""
    ea, eb = errors.get(a), errors.get(b)
    if not ea or not eb:
        return None
    seeds = sorted(s for s in ea if s in eb or -1 in eb)
    if not seeds:
        return None
    gaps = []
    for s in seeds:
        va, vb = np.asarray(ea[s], float), np.asarray(eb[s if s in eb else -1], float)
        if va.shape != vb.shape:
            raise ExperimentError(f"novel task rows {a!r} and {b!r} at seed {s}: {va.size} against {vb.size} "
                                  "trials; expected the same trials")
        gaps.append(vb - va)
    per_trial = np.mean(gaps, axis=0)
    se = float(np.std(per_trial, ddof=1) / np.sqrt(per_trial.size)) if per_trial.size > 1 else None
    return {"mean": float(per_trial.mean()), "se": se, "trials": int(per_trial.size), "seeds": seeds}


def _paired_verdict(g: dict | None) -> str:
    if g is None or g["se"] is None:
        return "paired: not available"
    v = ("below by more than 2 standard errors" if g["mean"] > 2 * g["se"] else
         "above by more than 2 standard errors" if g["mean"] < -2 * g["se"] else "within 2 standard errors")
    return (f"paired over {g['trials']} trials (seeds {', '.join(map(str, g['seeds']))}): gap {g['mean']:.4f} m, "
            f"{v} ({2 * g['se']:.4f})")


def _targets(rows: list[dict], search_ms: float | None, errors: dict | None = None) -> list[str]:
    by = {r["name"]: r for r in rows}
    out = []
    d = by.get("densephysnet")
    if d:
        for other in ("densephysnet_slide", "inverse", "pushnet", "prior"):
            if other not in by:
                continue
            o = by[other]["error_m"]
            if other in REFERENCES:  # one number: the seeds' spread of DensePhysNet alone
                se = d["error_m"]["std"] / np.sqrt(d["error_m"]["n"]) if d["error_m"]["n"] > 1 else None
                gap = o["mean"] - d["error_m"]["mean"]
                verdict = ("spread unknown (fewer than 2 seeds)" if se is None else
                           f"gap {gap:.4f} m, " + ("below by more than 2 standard errors" if gap > 2 * se else
                                                   "not below by 2 standard errors") + f" ({2 * se:.4f})")
            else:
                verdict = separation(d["error_m"], o, 4)
            if errors is not None:
                verdict += "; " + _paired_verdict(paired_gap(errors, "densephysnet", other))
            out.append(f"- DensePhysNet slide + collide ({d['error_m']['mean']:.4f} m) below {LABELS[other]} "
                       f"({o['mean']:.4f} m): {verdict}")
        if "true_properties" in by:
            ratio = d["error_m"]["mean"] / by["true_properties"]["error_m"]["mean"]
            out.append(f"- within 1.5x of the true-properties reference: {ratio:.2f}x: " + ("**yes**" if ratio <= 1.5 else "**no**"))
    if search_ms is not None:
        out.append(f"- the 121-candidate search <= 2 s per trial on one core: {search_ms:.0f} ms (mean, in this run)")
    return out


def analyse(exp: DictConfig, results: list[RunResult], out_dir: Path, seeds: list[int]) -> Analysis:
    from densephys.envs import DensePhysEnv
    from densephys.envs.novel_task import CubeHitTask

    p = _params(exp, str(results[0].cfg.scale.name))
    step = int(p["interactions"])
    t_start = time.perf_counter()
    for r in results:
        if r.env not in ("slide_collide", "slide"):
            raise ExperimentError(f"novel_task runs are slide_collide or slide runs, got env {r.env!r}")
    # runs whose trials are kept in their metrics / run record (record_products) are not explored
    # again; the references (true properties, prior mean) are recomputed: they need no model
    kept = {id(r): got for r in results if (got := run_product(exp, r)) is not None}
    live = [r for r in results if id(r) not in kept]
    if kept:
        log(f"novel task: the trials of {len(kept)} run(s) are kept in their run records; exploring for "
            f"{len(live)} run(s) and the references")
    fitted = _fit_all(live, step)
    main = next((r for r in results if r.env == "slide_collide"), results[0])
    envs = {main.env: DensePhysEnv(_task_config(main), max_steps=None)}
    for r in live:
        if r.env not in envs:
            envs[r.env] = DensePhysEnv(_task_config(r), max_steps=None)
    base_cfg = envs[main.env].config
    hit_task = CubeHitTask(task_config=base_cfg, obs_mode="none")
    try:
        trange, range_info = p["target_range"], None
        if trange is None:
            trange = range_info = measure_target_range(hit_task, _first_test_shape(base_cfg))
            log(f"novel task: targets {trange[0]:.3f}-{trange[1]:.3f} m north (the grid's reach on a prior-mean object)")
        cache = trial_cache(exp, results, "all", {**p, "target_range": list(trange), "interactions": step})
        res = run_trials(fitted, envs, hit_task, int(p["trials"]), step, int(p["seed"]), trange, cache=cache)
    finally:
        hit_task.close()
        for env in envs.values():
            env.close()
    _keep_and_merge(exp, results, live, kept, res)
    rows, dec_mae = _tables(res, seeds)
    search_ms = 1000 * float(np.mean(res["search_s"])) if res["search_s"] else None
    tables = {"rows": rows, "target_range_m": list(trange), "target_range_measured": range_info,
              "trials": int(p["trials"]), "interactions": step, "search_ms_mean": search_ms,
              "decoded_mean_abs_error": dec_mae, "seconds": time.perf_counter() - t_start,
              "paired_gaps_m": {o: paired_gap(res["errors"], "densephysnet", o)
                                for o in ("densephysnet_argmax", "densephysnet_slide", "inverse", "pushnet", *REFERENCES)
                                if o in res["errors"] and "densephysnet" in res["errors"]},
              "paper": OmegaConf.to_container(exp.paper, resolve=True)}
    lines = ["| method | distance to target (m) | sd over trials (m) | decoded mean abs. error: friction / mass (kg) |",
             "|---|---|---|---|"]
    for r in rows:
        mae = dec_mae.get(r["name"])
        lines.append(f"| {r['label']} | {fmt(r['error_m'], 4, seeds=None if r['name'] in REFERENCES else len(seeds))} | "
                     f"{r['trial_std_m']:.4f} | " + (f"{mae['friction']:.3f} / {mae['mass']:.4f}" if mae else "–") + " |")
    notes = [f"{p['trials']} trials on novel shapes with grid properties; the object starts at the workspace centre and is "
             f"explored with {step + 1} balanced-random interactions (the representation is read after {step}); the "
             f"cube (friction 0.25, the lowest this table allows; the paper's is 0.2) starts 0.01 m south of the "
             f"object's bounding circle; targets {trange[0]:.3f}-{trange[1]:.3f} m north of the object"
             + (" (the range the grid reaches on a prior-mean object, measured)" if range_info else "")
             + ". Mean ± std over training seeds of the mean distance over trials; references have no seeds.", ""]
    figures = {"novel_task": _plot(out_dir, exp.name, rows, res["decoded"])}
    return Analysis(tables, _targets(rows, search_ms, res["errors"]), lines, notes, figures)


def _keep_and_merge(exp: DictConfig, results: list[RunResult], live: list[RunResult], kept: dict, res: dict) -> None:
    """Keep each live run's trials (errors per row, decoded properties) as its product, for its run
    record; add the kept runs' trials to ``res``."""
    for r in live:
        keep_product(exp, r, {"errors": {n: res["errors"][n][r.seed] for n in _row_names(r)},
                              "decoded": [d for d in res["decoded"] if d["name"] == _row_name(r) and d["seed"] == r.seed]})
    from_records = {(_row_name(r), r.seed) for r in results if id(r) in kept}
    res["decoded"] = [d for d in res["decoded"] if (d["name"], d["seed"]) not in from_records]
    for r in results:
        if id(r) in kept:
            for n, v in kept[id(r)]["errors"].items():
                res["errors"].setdefault(n, {})[r.seed] = list(v)
            res["decoded"] += kept[id(r)]["decoded"]


def _first_test_shape(cfg) -> int:
    from densephys.envs.shapes import shape_ids

    return int(shape_ids("test", cfg.num_train_shapes, cfg.num_test_shapes)[0])


register_experiment("novel_task", analyse)
