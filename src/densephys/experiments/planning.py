"""Slide to target (paper 4.3): one planned slide of an unknown object, after 0..k exploration steps.

For each object family (``common``: m in [0.15, 0.16] kg, mu in [0.6, 0.8]; ``uncommon``:
m in [0.11, 0.13] or [0.18, 0.20], mu in [0.4, 0.5] or [0.9, 1.0]) and each trial, on novel
shapes: an episode of the runs' env with that property sampler; the balanced-random policy
explores; after each number of exploration steps in ``steps`` a target is drawn uniformly in a
disc of ``radius`` around the object (inside the workspace) and every planner chooses a slide
(:mod:`densephys.policies.planners`); the slide is executed in the simulator from that state
(:meth:`~densephys.envs.DensePhysTask.what_if`, which restores the scene, so that every planner
and step count sees the same exploration) and the distance of the object's end from the target is
scored. Every planner's memory is advanced on every exploration action (no flow given).

Planners: each trained run's model (DensePhysNet and the forward model enumerate the 64 slides
through their predicted flow; the inverse and Push-Net-style models read the goal image), and two
references simulated in SAPIEN: the object's true properties (the best the 64 slides allow) and the
training distribution's mean (the prior: what no inference gives).

The radius: by default the mean distance that the fastest slide moves a common object (measured
on ``radius_trials`` episodes of novel shapes), i.e. the largest disc the action set covers.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from densephys import keys
from densephys.camera import Camera
from densephys.experiments import Analysis, ExperimentError, RunResult, log, register_experiment
from densephys.experiments.records import trial_cache
from densephys.experiments.tables import fmt, mean_std, separation

REFERENCES = {"true_physics": "true", "prior": "prior"}
LABELS = {"densephysnet": "DensePhysNet", "forward": "forward model", "inverse": "inverse model",
          "pushnet": "Push-Net-style LSTM", "true_physics": "true physics (reference)",
          "prior": "prior mean (reference)"}
FAMILIES = ("common", "uncommon")


def _params(exp: DictConfig, scale: str) -> dict:
    """The experiment's trial settings, with the scale's entry of ``by_scale`` merged in."""
    p = {k: OmegaConf.to_container(v, resolve=True) if OmegaConf.is_config(v) else v
         for k, v in exp.items() if k in ("families", "steps", "trials", "radius", "radius_trials", "seed",
                                          "demo_trials")}
    p.update(OmegaConf.to_container(exp.by_scale, resolve=True).get(scale) or {})
    for f in p["families"]:
        if f not in FAMILIES:
            raise ExperimentError(f"experiment.families: {f!r} is not a family; expected some of {list(FAMILIES)}")
    steps = p["steps"]
    if not steps or any(not isinstance(s, int) or s < 0 for s in steps):
        raise ExperimentError(f"experiment.steps={steps!r}: expected a list of non-negative integers")
    if not isinstance(p["trials"], int) or p["trials"] < 1:
        raise ExperimentError(f"experiment.trials={p['trials']!r}: expected a positive integer")
    if p["radius"] is not None and not (isinstance(p["radius"], (int, float)) and p["radius"] > 0):
        raise ExperimentError(f"experiment.radius={p['radius']!r}: expected null (measured) or metres > 0")
    return p


def _make_env(run: RunResult, family: str):
    from torchrl.envs import TransformedEnv

    from densephys.envs import DensePhysEnv, SlideTarget, TaskConfig

    task = OmegaConf.to_container(run.cfg.env.task, resolve=True)
    task.update(property_sampler=family, shape_split="test")
    return TransformedEnv(DensePhysEnv(TaskConfig.from_dict(task), max_steps=None), SlideTarget())


def measure_radius(env, trials: int, seed: int) -> dict:
    """Distance (m) that the fastest slide moves a common object: the fastest slide from each
    episode's start towards the workspace centre (a direction that stays inside)."""
    from densephys import actions as A

    task = getattr(env, "base_env", env).task  # a TransformedEnv (planning) or the DensePhysEnv itself
    d = []
    for i in range(trials):
        env.set_seed(seed + 100_000 + i)
        td = env.reset()
        xy = td[keys.OBJECT_POSE][0, :2].double().numpy()
        ang = np.arctan2(-xy[1], -xy[0]) % (2 * np.pi)
        direction = int(round(ang / (2 * np.pi / A.NUM_DIRECTIONS))) % A.NUM_DIRECTIONS
        end = task.what_if(dict(type=A.SLIDE, object=0, direction=direction, speed=A.NUM_SPEEDS - 1, side=0))
        d.append(float(np.linalg.norm(end[0, :2] - xy)))
    return {"mean": float(np.mean(d)), "std": float(np.std(d, ddof=1)) if len(d) > 1 else 0.0, "n": len(d)}


def _planners(results: list[RunResult], env) -> dict[tuple[str, int], object]:
    from densephys.policies.planners import SimulatedPlanner, make_planner
    from densephys.training.folders import load_trained_model

    camera = Camera.from_info(env.base_env.camera_info())
    k = env.base_env.config.max_objects
    out = {}
    for r in results:
        out[(r.model, r.seed)] = make_planner(r.model, load_trained_model(r.folder), camera, k)
    for name, props in REFERENCES.items():
        out[(name, -1)] = SimulatedPlanner(env.base_env.task, props)
    return out


def _state_keys(td) -> list:
    return [k for k in (keys.MODEL_STATE, keys.PUSHNET_STATE) if k in td.keys()]


def run_trials(env, planners: dict, steps: list[int], trials: int, radius: float, seed: int,
               demo_trials: int = 0, demo_planner=None, progress: bool = False, cache=None) -> dict:
    """Run the trials of one family; returns per-planner, per-step lists of errors (m) and target
    distances, the planning times, the trials left out and the demo records (the first
    ``demo_trials`` trials: their depth frames, and the frame after ``demo_planner``'s slide at
    the last step count, executed for real).

    ``cache`` (a :class:`~densephys.experiments.records.TrialCache`) keeps each trial's record as it
    finishes and supplies those already kept: trial ``i`` depends on ``seed + i`` alone."""
    from tqdm.auto import tqdm

    errors = {name: {s: [] for s in steps} for name in planners}
    distances = {s: [] for s in steps}
    times = {name: [] for name in planners}
    demos, skipped = [], []
    for i in tqdm(range(trials), desc="planning trials", disable=not progress, leave=False):
        if cache is not None and i in cache:
            rec = cache[i]
        else:
            rec = _trial(env, planners, steps, radius, seed + i, demo=i < demo_trials, demo_planner=demo_planner)
            if cache is not None:
                cache.put(i, rec)
        for name in planners:
            for s, e in rec["errors"][name].items():
                errors[name][s].append(e)
            times[name] += rec["times"][name]
        for s, d in rec["distances"].items():
            distances[s].append(d)
        if rec["skipped"]:  # an exploration step pushed the object out: this trial's later step counts are missing
            skipped.append(i)
        if rec["demo"] is not None:
            demos.append({"trial": i, **rec["demo"]})
        if not progress and (i + 1) % 20 == 0:
            log(f"planning: trial {i + 1}/{trials}")
    return {"errors": errors, "distances": distances, "times": times, "skipped": skipped, "demos": demos}


def _trial(env, planners: dict, steps: list[int], radius: float, seed: int, demo: bool, demo_planner) -> dict:
    """One trial (episode seed ``seed``): every planner's error at every step count reached, the
    target distances, the planning times, whether exploration ended it early, and (``demo``) the
    depth frames with the planned and reached positions."""
    from torchrl.envs.utils import step_mdp

    from densephys.policies.exploration import BalancedRandomPolicy

    cfg = env.base_env.config
    errors = {name: {} for name in planners}
    distances, times = {}, {name: [] for name in planners}
    env.set_seed(seed)
    td = env.reset()
    explore = BalancedRandomPolicy(cfg, seed=seed)
    rng = np.random.default_rng(seed)
    states = {name: None for name in planners}
    frames = [td[keys.DEPTH][0].clone()]
    records = {}
    skipped = False
    last = max(steps)
    for step in range(last + 1):
        if step in steps:
            keep = demo_planner if (step == last and demo) else None
            records[step], distances[step], shown = _plan_at(env, planners, states, td, rng, radius, step, errors,
                                                             times, keep)
        if step == last:
            if demo and demo_planner in planners:
                frames.append(step_mdp(env.step(shown))[keys.DEPTH][0].clone())  # the end of the trial
            break
        td = explore(td)
        _advance(planners, states, td)
        td = step_mdp(env.step(td))
        frames.append(td[keys.DEPTH][0].clone())
        if bool(td[keys.OUT_OF_WORKSPACE].any()):
            skipped = True
            break
    return {"errors": errors, "distances": distances, "times": times, "skipped": skipped,
            "demo": {"frames": frames, "steps": records} if demo else None}


def _plan_at(env, planners: dict, states: dict, td, rng: np.random.Generator, radius: float, step: int,
             errors: dict, times: dict, keep) -> tuple[dict, float, Any]:
    """At step count ``step``: a target drawn around the object, every planner's slide planned
    (its time into ``times``) and simulated (its error into ``errors``). Returns ``(record, target
    distance, the planned tensordict of planner ``keep`` or None)``."""
    from densephys.envs import sample_target

    task, cfg = env.base_env.task, env.base_env.config
    xy = td[keys.OBJECT_POSE][0, :2].double().numpy()
    target = sample_target(rng, xy, radius, cfg.workspace_half)
    env.transform.set_target(target)
    obs = env.transform.observe(td.clone())
    distance = float(np.linalg.norm(target - xy))
    record = {"target": target, "start": xy, "planned": {}, "reached": {}}
    shown = None
    for name, planner in planners.items():
        ptd = obs.clone()
        if states[name] is not None:
            ptd.update(states[name])
        t0 = time.perf_counter()
        planner(ptd)
        times[name].append(time.perf_counter() - t0)
        action = {n: int(ptd["action", n]) for n in ("type", "object", "direction", "speed", "side")}
        reached = task.what_if(action)[0, :2].astype(np.float64)
        errors[name][step] = float(np.linalg.norm(reached - target))
        record["planned"][name] = ptd[keys.PLANNED_POSITION].double().numpy()
        record["reached"][name] = reached
        if name == keep:
            shown = ptd.select(*(k for k in ptd.keys() if k not in (keys.NEXT,)))
    env.transform.clear_target()
    return record, distance, shown


def _advance(planners: dict, states: dict, td) -> None:
    """Every planner's history advanced by the exploration step in ``td`` (into ``states``)."""
    for name, planner in planners.items():
        ptd = td.clone()
        if states[name] is not None:
            ptd.update(states[name])
        with torch.no_grad():
            planner.advance(ptd)
        nxt = ptd.get("next", None)
        states[name] = nxt.select(*_state_keys(nxt)) if nxt is not None and _state_keys(nxt) else None


def _rows(per_seed: dict, families: list[str], steps: list[int]) -> list[dict]:
    """``tables.rows``: per planner name, family, steps: mean ± std over seeds of the mean error
    (m) and of the mean error relative to the mean target distance of the same trials."""
    rows = []
    for name in per_seed:
        for fam in families:
            for s in steps:
                errs, rels = [], []
                for seed, fam_runs in per_seed[name].items():
                    res = fam_runs.get(fam)
                    if res is None or not res["errors"][s]:
                        continue
                    e = float(np.mean(res["errors"][s]))
                    errs.append(e)
                    rels.append(e / float(np.mean(res["distances"][s])))
                rows.append({"name": name, "label": LABELS.get(name, name), "family": fam, "steps": s,
                             "error_m": mean_std(errs), "relative": mean_std(rels)})
    return rows


def _targets(rows: list[dict], steps: list[int], plan_ms: float | None) -> list[str]:
    at = {(r["name"], r["family"], r["steps"]): r for r in rows}
    s0, sk = min(steps), max(steps)
    out = []

    def get(name, fam, s):
        r = at.get((name, fam, s))
        return r["error_m"] if r and r["error_m"]["mean"] is not None else None

    dpn_u0, dpn_uk = get("densephysnet", "uncommon", s0), get("densephysnet", "uncommon", sk)
    if dpn_u0 and dpn_uk:
        out.append(f"- DensePhysNet, uncommon objects: error after {sk} steps ({dpn_uk['mean']:.3f} m) below after "
                   f"{s0} ({dpn_u0['mean']:.3f} m): {separation(dpn_uk, dpn_u0, 3)}")
        for other in ("forward", "inverse"):
            o = get(other, "uncommon", sk)
            if o:
                out.append(f"- DensePhysNet, uncommon, {sk} steps, below the {LABELS[other]} ({o['mean']:.3f} m): "
                           f"{separation(dpn_uk, o, 3)}")
    for fam in FAMILIES:
        d, t = get("densephysnet", fam, sk), get("true_physics", fam, sk)
        if d and t:
            ratio = d["mean"] / t["mean"]
            out.append(f"- DensePhysNet at {sk} steps within 1.5x of true physics, {fam}: {d['mean']:.3f} / "
                       f"{t['mean']:.3f} m = {ratio:.2f}x: " + ("**yes**" if ratio <= 1.5 else "**no**"))
    d, p = get("densephysnet", "uncommon", sk), get("prior", "uncommon", sk)
    if d and p:
        out.append(f"- DensePhysNet at {sk} steps below the prior mean, uncommon: {d['mean']:.3f} vs {p['mean']:.3f} m: "
                   + ("**yes**" if d["mean"] < p["mean"] else "**no**")
                   + (" (by more than 2 SE of the seeds)" if d["n"] > 1 and p["mean"] - d["mean"] > 2 * d["std"] / np.sqrt(d["n"]) else ""))
    r = at.get(("densephysnet", "common", sk))
    if r and r["relative"]["mean"] is not None:
        out.append(f"- DensePhysNet relative error on common objects <= 0.25 (paper ~0.36): {r['relative']['mean']:.2f}: "
                   + ("**yes**" if r["relative"]["mean"] <= 0.25 else "**no**"))
    if plan_ms is not None:
        out.append(f"- one planned DensePhysNet step (64 candidates) <= 50 ms: {plan_ms:.0f} ms in this run (mean, beside "
                   "the other planners; `python -m densephys.bench planner` times it alone)")
    return out


def _table(rows: list[dict], families: list[str], steps: list[int], seeds: int) -> list[str]:
    names = list(dict.fromkeys(r["name"] for r in rows))
    at = {(r["name"], r["family"], r["steps"]): r for r in rows}
    head = "| planner | " + " | ".join(f"{f}, {s} steps" for f in families for s in steps) + " |"
    lines = [head, "|---|" + "---|" * (len(families) * len(steps))]
    for name in names:
        cells = []
        for f in families:
            for s in steps:
                r = at[(name, f, s)]
                n = None if name in REFERENCES else seeds
                cells.append(f"{fmt(r['error_m'], 3, seeds=n)} m ({fmt(r['relative'], 2)})")
        lines.append(f"| {LABELS.get(name, name)} | " + " | ".join(cells) + " |")
    return lines


def _plot(out_dir: Path, name: str, rows: list[dict], families: list[str], steps: list[int]) -> Path:
    from densephys.training.pictures import pyplot

    plt = pyplot()
    fig, axes = plt.subplots(1, len(families), figsize=(5 * len(families), 3.8), squeeze=False)
    for ax, fam in zip(axes[0], families):
        for pname in dict.fromkeys(r["name"] for r in rows):
            rs = [r for r in rows if r["name"] == pname and r["family"] == fam]
            m = np.array([r["error_m"]["mean"] if r["error_m"]["mean"] is not None else np.nan for r in rs])
            sd = np.array([r["error_m"]["std"] or 0.0 for r in rs])
            style = "--" if pname in REFERENCES else "o-"
            ax.plot(steps, m, style, ms=4, label=LABELS.get(pname, pname))
            if pname not in REFERENCES:
                ax.fill_between(steps, m - sd, m + sd, alpha=0.2)
        ax.set_xlabel("exploration steps before the planned slide")
        ax.set_ylabel("distance to target (m)")
        ax.set_title(f"{fam} objects (mean ± std over seeds)")
        ax.set_ylim(bottom=0)
        ax.set_xticks(steps)
    axes[0][-1].legend(fontsize=8)
    fig.tight_layout()
    path = out_dir / f"{name}.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _demo_strip(path: Path, demo: dict, camera, planner: tuple[str, int], family: str) -> Path:
    """The depth frames of one trial, the target, the planned and the reached position (last step count)."""
    from densephys.training.pictures import pyplot

    plt = pyplot()
    frames = demo["frames"]
    step = max(demo["steps"])
    rec = demo["steps"][step]
    n = len(frames)
    fig, axes = plt.subplots(1, n, figsize=(max(2.2 * n, 6.6), 2.9), squeeze=False)

    def px(xy):
        uv = camera.project(torch.tensor([xy[0], xy[1], 0.0]))
        return float(uv[0]) - 0.5, float(uv[1]) - 0.5

    table = float(frames[0].max())
    for k, ax in enumerate(axes[0]):
        ax.imshow(frames[k].numpy(), cmap="gray", vmin=table - 0.06, vmax=table)
        ax.set_xticks([])
        ax.set_yticks([])
        title = "after the planned slide" if k == n - 1 else f"explore {k}" if k < step else f"plan (step {k})"
        ax.set_title(title, fontsize=8)
    for ax in axes[0][-2:]:
        ax.plot(*px(rec["target"]), "*", color="gold", ms=12)
    ax = axes[0][-1]
    t, r, p = px(rec["target"]), px(rec["reached"][planner]), rec["planned"][planner]
    ax.plot(*t, "*", color="gold", ms=12, label="target")
    if np.isfinite(p).all():
        ax.plot(*px(p), "co", ms=6, mfc="none", mew=2, label="planned")
    ax.plot(*r, "rx", ms=8, mew=2, label="reached")
    ax.legend(fontsize=6, loc="lower left")
    err = float(np.linalg.norm(rec["reached"][planner] - rec["target"]))
    fig.suptitle(f"{LABELS.get(planner[0], planner[0])} (seed {planner[1]}), {family} object, trial {demo['trial']}:\n"
                 f"{step} exploration steps, then one slide: {err * 100:.1f} cm from the target", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _family_trials(exp: DictConfig, results: list[RunResult], p: dict, fam: str, steps: list[int], seeds: list[int],
                   radius: float | None, radius_info: dict) -> tuple[dict, dict, Camera, float, dict]:
    """Every planner's trials on family ``fam`` (the target radius measured first where the config
    gives none); returns ``(trial results, planners, camera, radius, radius_info)``."""
    env = _make_env(results[0], fam)
    try:
        if radius is None:
            common = _make_env(results[0], "common")
            try:
                radius_info = measure_radius(common, int(p["radius_trials"]), int(p["seed"]))
            finally:
                common.close()
            radius = radius_info["mean"]
            log(f"planning: target radius {radius:.3f} m (fastest slide on common objects, "
                f"{radius_info['n']} episodes, sd {radius_info['std']:.3f})")
        planners = _planners(results, env)
        log(f"planning: {fam} objects, {p['trials']} trials, steps {steps}, {len(planners)} planners")
        demo_planner = ("densephysnet", seeds[0])
        cache = trial_cache(exp, results, fam, {**p, "family": fam, "radius": float(radius), "steps": steps,
                                                "planners": sorted(map(list, planners)),
                                                "demo_planner": list(demo_planner)})
        res = run_trials(env, planners, steps, int(p["trials"]), float(radius), int(p["seed"]),
                         demo_trials=int(p["demo_trials"]), demo_planner=demo_planner,
                         progress=bool(results[0].cfg.train.progress), cache=cache)
        camera = Camera.from_info(env.base_env.camera_info())
    finally:
        env.close()
    return res, planners, camera, radius, radius_info


def _notes(p: dict, radius: float, radius_info: dict, mean_d: dict, skipped: dict) -> list[str]:
    notes = [f"Distance (m) of the object from the target after one planned slide, mean ± std over seeds of the mean over "
             f"{p['trials']} trials per family (in brackets: relative to the mean target distance of the same trials). "
             f"Targets uniform in a disc of radius {radius:.3f} m around the object, inside the workspace"
             + (f" (the radius is the mean distance the fastest slide moves a common object, {radius_info['n']} "
                f"episodes, sd {radius_info['std']:.3f} m; the paper's is 0.25 m)" if radius_info else "")
             + f"; mean target distance {', '.join(f'{k} {v:.3f} m' for k, v in mean_d.items())}. "
             "The paper: ~0.06 m on common objects over a mean target distance of ~0.167 m (0.36). "
             "References are simulated in SAPIEN (one number, no seeds): *true physics* with the object's own "
             "properties, *prior mean* with the training distribution's mean.", ""]
    if any(skipped.values()):
        notes += [f"Trials whose exploration pushed the object out of the workspace (their later step counts are "
                  f"missing): {skipped}.", ""]
    return notes


def analyse(exp: DictConfig, results: list[RunResult], out_dir: Path, seeds: list[int]) -> Analysis:
    scale = str(results[0].cfg.scale.name)
    p = _params(exp, scale)
    families, steps = list(p["families"]), sorted(set(p["steps"]))
    per_seed: dict[str, dict[int, dict]] = {}
    radius_info, skipped, plan_times, demo_paths = {}, {}, [], {}
    t_start = time.perf_counter()
    radius = p["radius"]
    for fam in families:
        res, planners, camera, radius, radius_info = _family_trials(exp, results, p, fam, steps, seeds, radius,
                                                                    radius_info)
        skipped[fam] = res["skipped"]
        for (name, seed), _ in planners.items():
            one = {"errors": res["errors"][(name, seed)], "distances": res["distances"]}
            per_seed.setdefault(name, {}).setdefault(seed, {})[fam] = one
        plan_times += res["times"].get(("densephysnet", seeds[0]), [])
        for demo in res["demos"]:
            key = ("densephysnet", seeds[0])
            if key in planners:
                path = out_dir / f"planning_demo_{fam}_{demo['trial']}.png"
                demo_paths[f"demo_{fam}_{demo['trial']}"] = _demo_strip(path, demo, camera, key, fam)
    # references: one "seed" (-1)
    rows = _rows(per_seed, families, steps)
    plan_ms = 1000 * float(np.mean(plan_times)) if plan_times else None
    figures = {"planning": _plot(out_dir, exp.name, rows, families, steps), **demo_paths}
    mean_d = {fam: float(np.mean([d for s in steps for d in per_seed["true_physics"][-1][fam]["distances"][s]]))
              for fam in families}
    tables = {"rows": rows, "radius_m": float(radius), "radius_measured": radius_info or None,
              "mean_target_distance_m": mean_d, "trials": int(p["trials"]), "steps": steps, "families": families,
              "skipped_trials": skipped, "plan_ms_densephysnet": plan_ms,
              "seconds": time.perf_counter() - t_start, "paper": OmegaConf.to_container(exp.paper, resolve=True)}
    lines = _table(rows, families, steps, len(seeds))
    return Analysis(tables, _targets(rows, steps, plan_ms), lines, _notes(p, radius, radius_info, mean_d, skipped),
                    figures)


register_experiment("planning", analyse)
